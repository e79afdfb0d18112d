"""The guide and the code cannot drift apart: what the site generates matches the code's tables, every
error class and every learner has its page, the README stays a front page.  (The site itself is built
with `mkdocs build --strict` by .ci/run, beside the suite.)"""

from __future__ import annotations

import dataclasses
import importlib.util
import re
import typing
from pathlib import Path

import pytest

import cosim.errors
from cosim.learners import learner_class, registered_learners

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
spec = importlib.util.spec_from_file_location("api_docs", ROOT / "scripts" / "api_docs.py")
api_docs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(api_docs)


def documented_keys(markdown: str) -> dict[str, str]:
    """The keys of a page's key tables (``| `key` | type | unit | default | meaning |``) and their meaning."""
    keys = {}
    for line in markdown.splitlines():
        cells = line[2:-2].split(" | ", 4) if line.startswith("| `") and line.endswith(" |") else []
        if len(cells) == 5 and re.fullmatch(r"`[^`]+`", cells[0]) and "|" not in cells[4].replace("\\|", ""):
            keys[cells[0].strip("`")] = cells[4].strip()      # a bare | in the meaning would split its cell
    return keys


def without_meaning(markdown: str) -> list[str]:
    """The key-table rows of a page whose meaning cell is empty (a field without a "doc")."""
    rows = [line for line in markdown.splitlines() if line.startswith("| `") and line.endswith("|")]
    return [line for line in rows if re.fullmatch(r"\| `[^`]+` \| [^|]* \| [^|]* \| [^|]* \|\s*\|", line)]


def recipe_dataclasses() -> list[type]:
    """Every dataclass whose fields are recipe keys, as cosim.recipe's reference walks them."""
    from cosim.disturbance import NoiseSpec
    from cosim.models import MODEL_KINDS
    from cosim.recipe import EvaluateSection, LogSection, PlantSection, ReferenceSection, RunSection, SweepSection
    from cosim.references import REFERENCES

    return [RunSection, PlantSection, ReferenceSection, *REFERENCES.values(), *MODEL_KINDS.values(),
            *(learner_class(n).Params for n in registered_learners()), NoiseSpec, EvaluateSection, LogSection,
            SweepSection]


def keys_of(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.init and f.name not in ("channels", "reference")]


def undocumented(classes, markdown: str) -> list[str]:
    """``Class.key`` for every key of ``classes`` that the page lacks or gives no meaning."""
    keys = documented_keys(markdown)
    return [f"{cls.__qualname__}.{key}" for cls in classes for key in keys_of(cls) if not keys.get(key)]


def rendered(page: str) -> str:
    path = DOCS / page
    return api_docs.on_page_markdown(path.read_text(), None, None, None)


def test_the_recipe_reference_page_documents_every_key_the_code_accepts():
    page = rendered("recipes.md")
    assert "<!-- cosim:" not in page                              # every marker was replaced
    assert undocumented(recipe_dataclasses(), page) == []
    assert without_meaning(page) == []                                # any table, any section ([machine] too)
    from cosim.recipe import reference_markdown
    assert reference_markdown() in page                               # the text recipes/README.md ends with
    assert re.search(r"^### How the signals connect$", page, re.M)          # its prose, one level down
    assert not re.search(r"^## How the signals connect$", page, re.M)


def test_a_key_added_in_code_without_docs_fails_the_check():
    @dataclasses.dataclass(frozen=True)
    class Params:
        kappa: float = dataclasses.field(default=1.0, metadata={"doc": "learning gain"})
        rho: float = 0.5                                          # a key without a "doc"

    from cosim.recipe import _table

    table = "\n".join(_table(Params))
    assert undocumented([Params], table) == [f"{Params.__qualname__}.rho"]
    assert without_meaning(table) == ["| `rho` | a number |  | 0.5 |  |"]
    assert undocumented([Params], table.replace("| `kappa`", "| `kapa`")) == [f"{Params.__qualname__}.kappa",
                                                                            f"{Params.__qualname__}.rho"]


def test_every_learner_has_a_page_with_its_docstring_and_its_keys():
    pages = {p.name: p.read_text() for p in (DOCS / "learners").glob("*.md")}
    for name in registered_learners():
        cls = learner_class(name)
        holding = [p for p, text in pages.items() if f"<!-- cosim: learner-keys {name} -->" in text]
        assert len(holding) == 1, f"learner {name!r}: no page (or several) in docs/learners/"
        text = pages[holding[0]]
        assert f"::: {cls.__module__}.{cls.__qualname__}" in text, f"{holding[0]}: {name}'s docstring not rendered"
        assert "Convergence" in (cls.__doc__ or ""), f"{name}: its docstring states no convergence condition"
        assert undocumented([cls.Params], rendered(f"learners/{holding[0]}")) == []


def test_every_error_class_has_an_example_and_a_fix_on_the_troubleshooting_page():
    page = (DOCS / "errors.md").read_text()
    classes = [c for c in vars(cosim.errors).values()
               if isinstance(c, type) and issubclass(c, cosim.errors.CosimError)]
    assert len(classes) >= 6
    for cls in classes:
        section = re.search(rf"^## `{cls.__name__}`.*?(?=^## |\Z)", page, re.M | re.S)
        assert section, f"docs/errors.md: no section for {cls.__name__}"
        if cls is not cosim.errors.CosimError:
            assert "<!-- docs-test: exit" in section[0] and "**Fix:**" in section[0], cls.__name__
            code = re.search(r"<!-- docs-test: exit (\d+)", section[0])[1]
            assert int(code) == cls.exit_code, f"{cls.__name__}: the page's example exits {code}"


def exit_table(markdown: str) -> dict[str, str]:
    block = re.search(r"^\| exit code \| meaning \|\n\|---\|---\|\n((?:\|.*\|\n)+)", markdown, re.M)
    assert block, "no exit-code table"
    return dict(re.findall(r"^\| ([\d /]+) \| (.*) \|$", block[1], re.M))


def test_the_exit_codes_are_the_same_in_the_readme_the_guide_and_the_code():
    readme, guide = exit_table((ROOT / "README.md").read_text()), exit_table((DOCS / "errors.md").read_text())
    assert list(readme) == list(guide) == ["0", "1", "2", "3", "4", "5", "130 / 143"]
    assert [v.split(" (see")[0] for v in readme.values()] == [v.split(" (see")[0] for v in guide.values()]
    codes = {v for k, v in vars(cosim.errors).items() if k.startswith("EXIT_")}
    assert codes == {0, 1, 2, 3, 4, 5, 130, 143}


def test_the_readme_is_a_front_page_with_the_two_fresh_machine_commands():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    install_and_run = "python3 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/cosim run recipes/two_mass_heuristic.toml"
    assert f"```bash\n{install_and_run}\n```" in readme            # the user install: no test extra
    assert "\n.venv/bin/python -m pytest -n 2\n```" in readme
    ci = (ROOT / ".ci" / "run").read_text()
    assert "\n.venv/bin/python -m pytest -n 2 " in ci and "-e '.[test,docs]'" in ci and "-e '.[test,docs]'" in readme
    assert ".venv/bin/mkdocs build --strict" in readme and ".venv/bin/mkdocs build --strict" in ci
    for link in re.findall(r"\]\((docs/[^)#]+)", readme):
        assert (ROOT / link).exists(), link


def test_every_page_is_in_the_nav_and_every_marker_expands():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in sorted(DOCS.rglob("*.md")) + [DOCS / "tutorial.ipynb"]:
        name = page.relative_to(DOCS).as_posix()
        assert re.search(rf":\s+{re.escape(name)}$", nav, re.M), f"{name} is not in mkdocs.yml's nav"
        for kind, argument in re.findall(r"<!-- cosim: ([a-z-]+)(?: ([\w.]+))? -->", page.read_text() if
                                         page.suffix == ".md" else ""):
            assert api_docs.generated(kind, argument or None).strip(), f"{name}: marker {kind} expands to nothing"


@pytest.mark.slow     # a fresh venv and an install from the package index: minutes
def test_the_readme_install_and_run_line_works_on_a_fresh_copy(tmp_path):
    """README's first command, verbatim, in a clean copy of the repository's tracked files."""
    import subprocess

    readme = (ROOT / "README.md").read_text()
    line = re.search(r"```bash\n(python3 -m venv \.venv && .*)\n```", readme)[1]
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        if (ROOT / name).is_file():
            (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / name).write_bytes((ROOT / name).read_bytes())
    result = subprocess.run(["bash", "-e", "-c", line], cwd=tmp_path, capture_output=True, text=True, timeout=1800)
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "runs" / "two_mass_heuristic" / "summary.json").exists()
    assert not (tmp_path / ".venv" / "bin" / "pytest").exists()     # the user install has no test extra
