<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="lv_predator"
  guid="{0d7f4b61-3c5e-4a8b-b2a4-lv-predator}"
  description="The predator half of the paper's Lotka-Volterra model (eq. 22): x2' = x2 (gamma x1 - delta) + x2 u2, x1 an input."
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="lv_predator" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0" tolerance="1e-10"/>
  <ModelVariables>
    <ScalarVariable name="x2" valueReference="1" description="predator population" causality="output" variability="continuous" initial="exact"><Real start="40.0"/></ScalarVariable>
    <ScalarVariable name="x1" valueReference="2" description="prey population, from the prey" causality="input" variability="continuous"><Real start="40.0"/></ScalarVariable>
    <ScalarVariable name="u2" valueReference="3" description="control of the predator rate" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="gamma" valueReference="4" causality="parameter" variability="fixed" initial="exact"><Real start="0.008"/></ScalarVariable>
    <ScalarVariable name="delta" valueReference="5" causality="parameter" variability="fixed" initial="exact"><Real start="0.008"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
