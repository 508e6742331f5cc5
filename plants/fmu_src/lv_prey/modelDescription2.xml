<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="lv_prey"
  guid="{5b0c7e0e-1f61-4d2a-9e1f-lv-prey}"
  description="The prey half of the paper's Lotka-Volterra model (eq. 22): x1' = x1 (alpha - beta x2) + x1 u1, x2 an input."
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="lv_prey" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0" tolerance="1e-10"/>
  <ModelVariables>
    <ScalarVariable name="x1" valueReference="1" description="prey population" causality="output" variability="continuous" initial="exact"><Real start="40.0"/></ScalarVariable>
    <ScalarVariable name="x2" valueReference="2" description="predator population, from the predator" causality="input" variability="continuous"><Real start="40.0"/></ScalarVariable>
    <ScalarVariable name="u1" valueReference="3" description="control of the prey rate" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="alpha" valueReference="4" causality="parameter" variability="fixed" initial="exact"><Real start="0.25"/></ScalarVariable>
    <ScalarVariable name="beta" valueReference="5" causality="parameter" variability="fixed" initial="exact"><Real start="0.25"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
