"""Build ``tests/typed_fmu``: an FMI 3.0 co-simulation FMU of our own with Float32, integer and Boolean
inputs and outputs (its model is described in typed.c), compiled with the machine's C compiler against
the FMI headers fmpy ships, zipped with its hand-written modelDescription.xml."""

from __future__ import annotations

import subprocess
import zipfile
from pathlib import Path

from cosim.fmu import build as fmu_build

SOURCE = Path(__file__).resolve().parent / "typed_fmu"


def build_typed(folder: Path) -> Path:
    """``folder/typed.fmu``, freshly compiled (no fast-math, no FMA contraction: the float32 lag must be
    the float32 arithmetic an independent NumPy computation does)."""
    folder = Path(folder)
    library = folder / "typed.so"
    subprocess.run([*fmu_build.find_compiler().split(), "-std=c99", "-O2", "-ffp-contract=off", "-Wall",
                    "-fPIC", "-shared", f"-I{fmu_build._fmi_headers()}", str(SOURCE / "typed.c"), "-o", str(library),
                    "-lm"], check=True, capture_output=True)
    fmu = folder / "typed.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.write(SOURCE / "modelDescription.xml", "modelDescription.xml")
        zf.write(library, f"binaries/{fmu_build._platform_folder(3)}/typed.so")
    return fmu
