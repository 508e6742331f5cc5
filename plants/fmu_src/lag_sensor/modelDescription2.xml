<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="lag_sensor"
  guid="{c41a9e08-2b7d-4e36-9f1c-lag-sensor}"
  description="A sensor with a first-order lag: T y' = u - y."
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="lag_sensor" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0" tolerance="1e-10"/>
  <ModelVariables>
    <ScalarVariable name="y" valueReference="1" description="measured value" causality="output" variability="continuous" initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" description="measured quantity" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="T" valueReference="3" description="time constant [s]" causality="parameter" variability="fixed" initial="exact"><Real start="0.05"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
