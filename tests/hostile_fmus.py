"""The hostile FMU corpus (tests/hostile_fmus), built from our own sources — import it from any test.

``build_hostile(name, tmp_path) -> Path`` returns a fresh ``.fmu`` in ``tmp_path``, compiled by
:mod:`cosim.fmu.build` from a temporary copy of ``fmus/common`` plus the folders of
``tests/hostile_fmus/`` (the ``COSIM_FMU_SOURCES`` trick of :mod:`faulty`); the build cache makes
every build after the first a copy.  Every one of these plants hangs, stops, forks or damages the
process that steps it: step them only in a child process.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from cosim.fmu import build as fmu_build

from faulty import _env

HOSTILE_SOURCES = Path(__file__).resolve().parent / "hostile_fmus"
HOSTILE = tuple(sorted(p.name for p in HOSTILE_SOURCES.iterdir() if (p / "variables.toml").is_file()))


def hostile_sources(tmp_path: Path) -> Path:
    """A source tree with our FMI glue (unchanged) and the hostile plants."""
    root = Path(tmp_path) / "hostile-sources"
    if not root.exists():
        shutil.copytree(fmu_build.source_root() / "common", root / "common")
        shutil.copy(HOSTILE_SOURCES / "step_fault.h", root / "common")   # what the doStep faults share
        for name in HOSTILE:
            shutil.copytree(HOSTILE_SOURCES / name, root / name)
    return root


def build_hostile(name: str, tmp_path, fmi_version: int = 2) -> Path:
    """Build the hostile FMU ``name`` and return its path in ``tmp_path``."""
    if name not in HOSTILE:
        raise KeyError(f"unknown hostile FMU {name!r}; known: {', '.join(HOSTILE)}")
    tmp_path = Path(tmp_path)
    with _env(COSIM_FMU_SOURCES=str(hostile_sources(tmp_path))):
        built = fmu_build.build_fmu(name, fmi_version)
    target = tmp_path / f"{name}.fmu"
    shutil.copyfile(built.path, target)
    return target
