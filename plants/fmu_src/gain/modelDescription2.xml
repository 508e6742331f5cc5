<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="gain"
  guid="{77f0c2d5-9e3a-4b18-8d6f-gain}"
  description="A static gain y = k u: its output feeds through from its input (for algebraic loops)."
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="gain" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0" tolerance="1e-10"/>
  <ModelVariables>
    <ScalarVariable name="y" valueReference="1" description="k u" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="k" valueReference="3" causality="parameter" variability="fixed" initial="exact"><Real start="2.0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies="2"/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
