"""Every user error in a recipe: exit code 2, one line naming the file and the key, no traceback."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main

BAD = sorted((Path(__file__).parent / "bad_recipes").glob("*.toml"))


def expected_message(path: Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: "), path
    return first.removeprefix("# expect: ")


def test_there_are_at_least_twelve():
    assert len(BAD) >= 12


@pytest.mark.parametrize("recipe", BAD, ids=[p.stem for p in BAD])
def test_bad_recipe_gives_one_clear_line_and_exit_2(recipe, tmp_path, capsys):
    code = main(["run", str(recipe), "--output", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0, err
    assert err.startswith(f"cosim: error: {recipe}"), err          # names the file first
    assert re.search(expected_message(recipe), err), err


def test_missing_recipe_file_and_no_traceback_from_the_real_command(tmp_path):
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(tmp_path / "nope.toml")],
                            capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip() == f"cosim: error: {tmp_path / 'nope.toml'}: no such recipe file"
    one = subprocess.run([sys.executable, "-m", "cosim", "run", str(BAD[0])], capture_output=True, text=True)
    assert one.returncode == 2 and "Traceback" not in one.stderr


def test_recipes_readme_documents_every_key_as_the_code_checks_them():
    """recipes/README.md's key tables are generated from the dataclasses that parse recipes."""
    from cosim.recipe import reference_markdown

    readme = (Path(__file__).resolve().parent.parent / "recipes" / "README.md").read_text()
    assert readme.rstrip().endswith(reference_markdown().rstrip()), "run: python -m cosim.recipe"
