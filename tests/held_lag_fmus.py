"""held_lag: our own FMU with a continuous-time and a discrete-time input (tests/held_lag_fmu/held_lag.c),
FMI 2.0 and 3.0, offering model exchange, co-simulation or both — import it from any test.

``build_held_lag(tmp, fmi_version, interfaces=("model_exchange", "co_simulation")) -> Path`` compiles
the C source with the system C compiler, writes its modelDescription.xml and zips a ``.fmu`` into
``tmp``.  The model (see the C file): ``x' = (u - x)/T``, ``q = d`` taken at each event, outputs
``y = x`` and ``z = q + C x``, with T = 0.2 s and C = 0.5.  ``d`` is a discrete-variability input:
the FMU refuses it in continuous-time mode, as the Modelica Reference-FMUs do.
"""

from __future__ import annotations

import os
import subprocess
import zipfile
from pathlib import Path

SOURCE = Path(__file__).resolve().parent / "held_lag_fmu" / "held_lag.c"
T_LAG, C_MIX = 0.2, 0.5
TOKEN = "{8c4e810f-3df3-4a00-8276-176fa3c9d990}"
STEP = 0.05

_FMI2 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="held_lag" guid="{token}" generationTool="cosim tests"
    variableNamingConvention="flat" numberOfEventIndicators="0">
{interfaces}
  <DefaultExperiment startTime="0" stopTime="2" stepSize="{step}"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="1" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="d" valueReference="2" causality="input" variability="discrete"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="x" valueReference="3" causality="local" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="4" causality="local" variability="continuous"><Real derivative="3"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="5" causality="output" variability="continuous"><Real/></ScalarVariable>
    <ScalarVariable name="z" valueReference="6" causality="output" variability="continuous"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="5" dependencies="3"/><Unknown index="6" dependencies="2 3"/></Outputs>
    <Derivatives><Unknown index="4" dependencies="1 3"/></Derivatives>
    <InitialUnknowns><Unknown index="4"/><Unknown index="5"/><Unknown index="6"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""

_FMI3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="held_lag" instantiationToken="{token}" generationTool="cosim tests"
    variableNamingConvention="flat">
{interfaces}
  <DefaultExperiment startTime="0" stopTime="2" stepSize="{step}"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="u" valueReference="1" causality="input" variability="continuous" start="0"/>
    <Float64 name="d" valueReference="2" causality="input" variability="discrete" start="0"/>
    <Float64 name="x" valueReference="3" causality="local" variability="continuous" initial="exact" start="0"/>
    <Float64 name="der(x)" valueReference="4" causality="local" variability="continuous" derivative="3"/>
    <Float64 name="y" valueReference="5" causality="output" variability="continuous"/>
    <Float64 name="z" valueReference="6" causality="output" variability="continuous"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="5" dependencies="3"/>
    <Output valueReference="6" dependencies="2 3"/>
    <ContinuousStateDerivative valueReference="4" dependencies="1 3"/>
    <InitialUnknown valueReference="4"/>
    <InitialUnknown valueReference="5"/>
    <InitialUnknown valueReference="6"/>
  </ModelStructure>
</fmiModelDescription>
"""

_ELEMENTS = {
    (2, "model_exchange"): '  <ModelExchange modelIdentifier="held_lag"/>',
    (2, "co_simulation"): '  <CoSimulation modelIdentifier="held_lag" canHandleVariableCommunicationStepSize="true"/>',
    (3, "model_exchange"): '  <ModelExchange modelIdentifier="held_lag"/>',
    (3, "co_simulation"): '  <CoSimulation modelIdentifier="held_lag" canHandleVariableCommunicationStepSize="true" '
                          'hasEventMode="false"/>',
}


_LIBRARIES: dict[int, Path] = {}   # compiled once per test session and FMI version


def _compiled(fmi_version: int, tmp: Path) -> Path:
    library = _LIBRARIES.get(fmi_version)
    if library is None or not library.is_file():
        library = tmp / f"held_lag-fmi{fmi_version}.so"
        flags = ["-DFMI3"] if fmi_version == 3 else []
        subprocess.run([os.environ.get("CC", "cc"), "-std=c99", "-O2", "-shared", "-fPIC", *flags, "-o", str(library),
                        str(SOURCE), "-lm"], check=True, capture_output=True)
        _LIBRARIES[fmi_version] = library
    return library


def build_held_lag(tmp, fmi_version: int = 2, interfaces=("model_exchange", "co_simulation")) -> Path:
    """Compile held_lag for FMI ``fmi_version`` and zip it, declaring ``interfaces``; return the .fmu."""
    tmp = Path(tmp)
    tag = "-".join(sorted(interfaces))
    folder = tmp / f"held_lag{fmi_version}-{tag}"
    folder.mkdir(parents=True, exist_ok=True)
    library = _compiled(fmi_version, tmp)
    text = (_FMI2 if fmi_version == 2 else _FMI3).format(
        token=TOKEN, step=STEP, interfaces="\n".join(_ELEMENTS[fmi_version, i] for i in interfaces))
    platform = "linux64" if fmi_version == 2 else "x86_64-linux"
    fmu = tmp / f"held_lag{fmi_version}-{tag}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("modelDescription.xml", text)
        archive.write(library, f"binaries/{platform}/held_lag.so")
        archive.write(SOURCE, "sources/held_lag.c")
    return fmu
