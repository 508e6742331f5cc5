<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="3.0"
  modelName="LotkaVolterra"
  instantiationToken="{6a3e1c52-8f0d-4b7e-9d21-lotka-volterra}"
  description="Controlled Lotka-Volterra predator-prey model (eq. 22, Table 1 of the PMP-NMPC paper)"
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="structured">
  <CoSimulation modelIdentifier="lotka_volterra" canHandleVariableCommunicationStepSize="true"
    providesIntermediateUpdate="false" canReturnEarlyAfterIntermediateUpdate="false"
    hasEventMode="false" fixedInternalStepSize="0"/>
  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="20" tolerance="1e-10" stepSize="0.001"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" unit="s"/>
    <Float64 name="x1" valueReference="1" description="prey population" causality="output" variability="continuous" initial="exact" start="40"/>
    <Float64 name="x2" valueReference="2" description="predator population" causality="output" variability="continuous" initial="exact" start="40"/>
    <Float64 name="u1" valueReference="5" description="control of the prey rate" causality="input" variability="continuous" unit="1/s" start="0"/>
    <Float64 name="u2" valueReference="6" description="control of the predator rate" causality="input" variability="continuous" unit="1/s" start="0"/>
    <Float64 name="alpha" valueReference="7" causality="parameter" variability="fixed" unit="1/s" start="0.25"/>
    <Float64 name="beta" valueReference="8" causality="parameter" variability="fixed" unit="1/s" start="0.25"/>
    <Float64 name="gamma" valueReference="9" causality="parameter" variability="fixed" unit="1/s" start="0.008"/>
    <Float64 name="delta" valueReference="10" causality="parameter" variability="fixed" unit="1/s" start="0.008"/>
    <Int32 name="max_steps" valueReference="11" description="most internal integrator steps per doStep" causality="parameter" variability="fixed" start="100000"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="1" dependencies=""/>
    <Output valueReference="2" dependencies=""/>
  </ModelStructure>
</fmiModelDescription>
