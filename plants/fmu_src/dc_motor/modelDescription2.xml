<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="dc_motor"
  guid="{9a2d6c3e-7b41-4f0e-8c55-dc-motor}"
  description="An armature-controlled DC motor: L i' = V - R i - Ke omega; its torque tau = Kt i (no feedthrough)."
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="dc_motor" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0" tolerance="1e-10"/>
  <ModelVariables>
    <ScalarVariable name="i" valueReference="1" description="armature current [A]" causality="output" variability="continuous" initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="tau" valueReference="2" description="motor torque [N m]" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="V" valueReference="3" description="armature voltage [V]" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="omega" valueReference="4" description="shaft speed [rad/s], from the load" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="R" valueReference="5" description="armature resistance [Ohm]" causality="parameter" variability="fixed" initial="exact"><Real start="1.0"/></ScalarVariable>
    <ScalarVariable name="L" valueReference="6" description="armature inductance [H]" causality="parameter" variability="fixed" initial="exact"><Real start="0.05"/></ScalarVariable>
    <ScalarVariable name="Kt" valueReference="7" description="torque constant [N m/A]" causality="parameter" variability="fixed" initial="exact"><Real start="0.1"/></ScalarVariable>
    <ScalarVariable name="Ke" valueReference="8" description="back-emf constant [V s/rad]" causality="parameter" variability="fixed" initial="exact"><Real start="0.1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
      <Unknown index="2" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
