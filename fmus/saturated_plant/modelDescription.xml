<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="SaturatedPlant" guid="{GUID}"
  description="paper plant (s-5)/((s+5)(s+10)) behind an input saturation |u| &lt;= umax"
  generationTool="cosim.fmu_build" variableNamingConvention="structured" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="SaturatedPlant" completedIntegratorStepNotNeeded="true"/>
  <CoSimulation modelIdentifier="SaturatedPlant" canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="true"/>
  <LogCategories>
    <Category name="logStatusError"/>
  </LogCategories>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="x[1]" valueReference="2" causality="local" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="x[2]" valueReference="3" causality="local" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(x[1])" valueReference="4" causality="local" variability="continuous" initial="calculated"><Real derivative="3"/></ScalarVariable>
    <ScalarVariable name="der(x[2])" valueReference="5" causality="local" variability="continuous" initial="calculated"><Real derivative="4"/></ScalarVariable>
    <ScalarVariable name="umax" valueReference="6" causality="parameter" variability="fixed" initial="exact"><Real start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="2" dependencies="3 4"/></Outputs>
    <Derivatives>
      <Unknown index="5" dependencies="4"/>
      <Unknown index="6" dependencies="1 3 4"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2"/>
      <Unknown index="5"/>
      <Unknown index="6"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
