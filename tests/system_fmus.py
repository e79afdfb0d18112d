"""Small FMUs for the system tests, made by rewriting the modelDescription.xml of the bundled ``lti``
FMU (FMI 2.0); the binary is unchanged, so they step exactly as ``lti`` does.

- ``strictly_proper(tmp)``: ``y`` declares ``dependencies=""`` — no direct feedthrough from ``u``,
  which is true of lti's default (num[0] = 0) and lets a feedback loop through it be ordered;
- ``integer_output(tmp)``: one more output ``mode`` of type Integer (never read: a connection from it
  is refused before any step);
- ``typed_fmu(tmp, fmi_version)``: the test-only plant ``tests/typed_fmus/typed`` built as an FMU:
  Integer ``count = start + stride k``, Boolean ``odd``, Real ``level = 100 count`` (depending on no
  input), and ``y = g x + (on ? n : 0) + u`` from an Integer ``n``, a Boolean ``on``, Reals ``x`` (in
  m) and ``u``; Integer ``twice = 2 n``.  A system connects two instances of it.
"""

from __future__ import annotations

import os
import re
import shutil
import zipfile
from pathlib import Path

from cosim.fmu import build as fmu_build


def _rewrite(tmp: Path, name: str, change) -> Path:
    source = fmu_build.build_fmu("lti", 2).path
    out = Path(tmp) / f"{name}.fmu"
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                text = change(data.decode())
                data = text.encode()
            dst.writestr(info, data)
    return out


def _y_index(text: str) -> str:
    names = re.findall(r'<ScalarVariable name="([^"]+)"', text)
    return str(names.index("y") + 1)


def strictly_proper(tmp: Path) -> Path:
    def change(text):
        index = _y_index(text)
        outputs = text[text.index("<Outputs>"): text.index("</Outputs>")]
        patched = outputs.replace(f'<Unknown index="{index}" />', f'<Unknown index="{index}" dependencies="" />')
        assert patched != outputs
        return text.replace(outputs, patched)
    return _rewrite(tmp, "lti_strictly_proper", change)


def integer_output(tmp: Path) -> Path:
    def change(text):
        vr = max(int(x) for x in re.findall(r'valueReference="(\d+)"', text)) + 1
        variable = (f'    <ScalarVariable name="mode" valueReference="{vr}" causality="output" variability="discrete">\n'
                    '      <Integer />\n    </ScalarVariable>\n  </ModelVariables>')
        text = text.replace("  </ModelVariables>", variable)
        count = len(re.findall(r"<ScalarVariable ", text))
        return text.replace("</Outputs>", f'  <Unknown index="{count}" />\n    </Outputs>', 1)
    return _rewrite(tmp, "lti_integer_output", change)


TYPED_SOURCES = Path(__file__).resolve().parent / "typed_fmus"


def typed_fmu(tmp: Path, fmi_version: int = 2, name: str = "typed") -> Path:
    """The FMI ``fmi_version`` build of the test-only plant ``name`` of ``tests/typed_fmus``, copied to
    ``tmp/<name>_fmi<version>.fmu`` (built from a copy of fmus/common plus the plant, as
    tests/test_fmi3_arrays.py builds its own)."""
    root = Path(tmp) / f"typed-sources-{name}"
    if not root.is_dir():
        shutil.copytree(fmu_build.source_root() / "common", root / "common")
        shutil.copytree(TYPED_SOURCES / name, root / name)
    old = os.environ.get("COSIM_FMU_SOURCES")
    os.environ["COSIM_FMU_SOURCES"] = str(root)
    try:
        built = fmu_build.build_fmu(name, fmi_version)
    finally:
        if old is None:
            os.environ.pop("COSIM_FMU_SOURCES")
        else:
            os.environ["COSIM_FMU_SOURCES"] = old
    target = Path(tmp) / f"{name}_fmi{fmi_version}.fmu"
    shutil.copyfile(built.path, target)
    return target
