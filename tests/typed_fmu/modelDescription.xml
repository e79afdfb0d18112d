<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="typed" instantiationToken="{5f0a3c1e-7e0b-4d59-9a43-typed0000001}"
  description="two first-order lags, in float64 and float32, with integer and Boolean I/O" generationTool="cosim tests"
  variableNamingConvention="flat">
  <CoSimulation modelIdentifier="typed" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUState="false"/>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.1"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="u64" valueReference="1" causality="input" variability="continuous" start="0" description="input of the float64 lag"/>
    <Float32 name="u32" valueReference="2" causality="input" variability="continuous" start="0" description="input of the float32 lag"/>
    <Int32 name="k" valueReference="3" causality="input" variability="discrete" start="0" description="offset of level"/>
    <Boolean name="b" valueReference="4" causality="input" variability="discrete" start="false" description="unused switch"/>
    <Float64 name="y64" valueReference="5" causality="output" variability="continuous" description="x64"/>
    <Float32 name="y32" valueReference="6" causality="output" variability="continuous" description="x32"/>
    <Float32 name="echo32" valueReference="7" causality="output" variability="continuous" description="u32 as received"/>
    <UInt16 name="steps" valueReference="8" causality="output" variability="discrete" description="doSteps since initialization"/>
    <Int32 name="level" valueReference="9" causality="output" variability="discrete" description="floor(100 x64) + k"/>
    <Int64 name="below" valueReference="10" causality="output" variability="discrete" description="2^53 - steps"/>
    <Boolean name="on" valueReference="11" causality="output" variability="discrete" description="x64 &gt; 0.5"/>
    <Float64 name="a" valueReference="12" causality="parameter" variability="fixed" start="0.9" description="pole of the float64 lag"/>
    <Float32 name="a32" valueReference="13" causality="parameter" variability="fixed" start="0.75" description="pole of the float32 lag"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="5"/>
    <Output valueReference="6"/>
    <Output valueReference="7" dependencies="2"/>
    <Output valueReference="8"/>
    <Output valueReference="9"/>
    <Output valueReference="10"/>
    <Output valueReference="11"/>
    <InitialUnknown valueReference="5"/>
    <InitialUnknown valueReference="6"/>
    <InitialUnknown valueReference="7"/>
    <InitialUnknown valueReference="8"/>
    <InitialUnknown valueReference="9"/>
    <InitialUnknown valueReference="10"/>
    <InitialUnknown valueReference="11"/>
  </ModelStructure>
</fmiModelDescription>
