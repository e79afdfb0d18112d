"""Small FMUs for the system tests, made by rewriting the modelDescription.xml of the bundled ``lti``
FMU (FMI 2.0); the binary is unchanged, so they step exactly as ``lti`` does.

- ``strictly_proper(tmp)``: ``y`` declares ``dependencies=""`` — no direct feedthrough from ``u``,
  which is true of lti's default (num[0] = 0) and lets a feedback loop through it be ordered;
- ``integer_output(tmp)``: one more output ``mode`` of type Integer (never read: a connection from it
  is refused before any step).
"""

from __future__ import annotations

import re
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
