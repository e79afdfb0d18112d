"""The API reference builds from the docstrings (scripts/api_docs.py, pdoc) with no broken reference."""

import importlib.util
import sys
from pathlib import Path
import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "api_docs.py"
spec = importlib.util.spec_from_file_location("api_docs", SCRIPT)
api_docs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(api_docs)


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_the_api_reference_builds_without_a_broken_reference(tmp_path):
    assert api_docs.build(tmp_path) == []
    page = (tmp_path / "cosim" / "api.html").read_text()
    for name in ("load_recipe", "run", "sweep", "analyze", "open_plant", "Run", "Session"):
        assert f'id="{name}"' in page
    assert 'href="recipe.html#Recipe"' in page        # a reference that resolved


def test_a_broken_reference_is_found(tmp_path, monkeypatch):
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "brokenref.py").write_text(
        '"""See `cosim.api.no_such_function`, `cosim.api.run` and [the guide](guide.html#nowhere)."""\n')
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    problems = api_docs.build(tmp_path / "out", ["brokenref", "cosim.api"], ["brokenref.html"])
    assert problems == ["brokenref.html: `cosim.api.no_such_function` links to nothing documented",
                        "brokenref.html: link 'guide.html#nowhere' reaches no page"]
    sys.modules.pop("brokenref", None)
