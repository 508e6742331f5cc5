<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="inertia_load"
  guid="{3e8b1f27-5d6a-4c93-a0e7-inertia-load}"
  description="A load inertia with viscous friction: J omega' = tau - b omega."
  generationTool="cosim-pmp plants/fmu_src"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="inertia_load" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0" tolerance="1e-10"/>
  <ModelVariables>
    <ScalarVariable name="omega" valueReference="1" description="shaft speed [rad/s]" causality="output" variability="continuous" initial="exact"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="tau" valueReference="2" description="driving torque [N m]" causality="input" variability="continuous"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="J" valueReference="3" description="inertia [kg m^2]" causality="parameter" variability="fixed" initial="exact"><Real start="0.01"/></ScalarVariable>
    <ScalarVariable name="b" valueReference="4" description="viscous friction [N m s/rad]" causality="parameter" variability="fixed" initial="exact"><Real start="0.01"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
