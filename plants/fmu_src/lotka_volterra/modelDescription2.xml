<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="LotkaVolterra"
  guid="{6a3e1c52-8f0d-4b7e-9d21-lotka-volterra}"
  description="Controlled Lotka-Volterra predator-prey model (eq. 22, Table 1 of the PMP-NMPC paper)"
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="lotka_volterra" canNotUseMemoryManagementFunctions="true"/>
  <CoSimulation modelIdentifier="lotka_volterra" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <UnitDefinitions>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="20" tolerance="1e-10" stepSize="0.001"/>
  <ModelVariables>
    <!-- 1 --><ScalarVariable name="x1" valueReference="1" description="prey population" causality="output" variability="continuous" initial="exact"><Real start="40"/></ScalarVariable>
    <!-- 2 --><ScalarVariable name="x2" valueReference="2" description="predator population" causality="output" variability="continuous" initial="exact"><Real start="40"/></ScalarVariable>
    <!-- 3 --><ScalarVariable name="der(x1)" valueReference="3" causality="local" variability="continuous" initial="calculated"><Real derivative="1"/></ScalarVariable>
    <!-- 4 --><ScalarVariable name="der(x2)" valueReference="4" causality="local" variability="continuous" initial="calculated"><Real derivative="2"/></ScalarVariable>
    <!-- 5 --><ScalarVariable name="u1" valueReference="5" description="control of the prey rate" causality="input" variability="continuous"><Real unit="1/s" start="0"/></ScalarVariable>
    <!-- 6 --><ScalarVariable name="u2" valueReference="6" description="control of the predator rate" causality="input" variability="continuous"><Real unit="1/s" start="0"/></ScalarVariable>
    <!-- 7 --><ScalarVariable name="alpha" valueReference="7" causality="parameter" variability="fixed" initial="exact"><Real unit="1/s" start="0.25"/></ScalarVariable>
    <!-- 8 --><ScalarVariable name="beta" valueReference="8" causality="parameter" variability="fixed" initial="exact"><Real unit="1/s" start="0.25"/></ScalarVariable>
    <!-- 9 --><ScalarVariable name="gamma" valueReference="9" causality="parameter" variability="fixed" initial="exact"><Real unit="1/s" start="0.008"/></ScalarVariable>
    <!-- 10 --><ScalarVariable name="delta" valueReference="10" causality="parameter" variability="fixed" initial="exact"><Real unit="1/s" start="0.008"/></ScalarVariable>
    <!-- 11 --><ScalarVariable name="max_steps" valueReference="11" description="most internal integrator steps per doStep" causality="parameter" variability="fixed" initial="exact"><Integer start="100000"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
      <Unknown index="2" dependencies=""/>
    </Outputs>
    <Derivatives>
      <Unknown index="3" dependencies="1 2 5"/>
      <Unknown index="4" dependencies="1 2 6"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="3" dependencies="1 2 5 7 8"/>
      <Unknown index="4" dependencies="1 2 6 9 10"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
