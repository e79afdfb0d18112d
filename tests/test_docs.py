"""Every ```python, ```bash and ```sh block of README.md and docs/**/*.md runs, as a reader would run it.

The collector is this file's own (``blocks``, ``run_page``), tested below on pages made to fail.

How a page's blocks run:
- in the order they appear, in one folder shared by every page (``docs_folder``: a copy of recipes/,
  and ``.venv`` standing for this interpreter's environment), so ``runs/`` collects every page's runs;
- a bash/sh block through ``bash -e -o pipefail``, with this environment's ``bin`` first on PATH;
- the python blocks of a page in one namespace, in this process, as a notebook's cells would;
- a block whose first line is ``# not run by the tests: REASON`` is not run: the reason is in the
  block, where the reader sees it (a block that installs from scratch, or needs a cluster);
- a comment ``<!-- docs-test: ... -->`` on the line before a block says how to check it, words
  read as a shell reads them:
  ``exit N``  the block ends with exit code N (else 0);
  ``output``  the block's stdout and stderr together are the next fenced block's text (``...``
              stands for any text within a line, a line ``...`` for any lines);
  ``sub OLD NEW``  run the block with OLD replaced by NEW (a smaller size: ``sub "--trials 10"
              "--trials 2"``); OLD must be in the block, so a stale one fails.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
import textwrap
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUNNABLE = {"python", "bash", "sh"}
SKIP = re.compile(r"^\s*# not run by the tests: (?P<reason>\S.*)$")
DIRECTIVE = re.compile(r"^\s*<!-- docs-test: (?P<words>.*?) -->\s*$")
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<ticks>```+)(?P<lang>[\w+-]*)[^\n`]*$")


@dataclass
class Block:
    """One fenced code block of a Markdown page."""

    path: Path
    line: int                       # 1-based line of the opening fence
    lang: str
    text: str
    directive: list[str] = field(default_factory=list)
    expected_output: str | None = None

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT) if self.path.is_relative_to(ROOT) else self.path}:{self.line}"

    @property
    def skip_reason(self) -> str | None:
        first = self.text.splitlines()[0] if self.text.strip() else ""
        match = SKIP.match(first)
        return match["reason"] if match else None


class DocError(AssertionError):
    """A block that failed, or a page whose markup the collector cannot read: names the file and line."""


def blocks(path: Path) -> list[Block]:
    """The fenced blocks of a Markdown file, each with the directive on the line before it."""
    lines = path.read_text().splitlines()
    found: list[Block] = []
    i = 0
    while i < len(lines):
        fence = FENCE.match(lines[i])
        if not fence:
            i += 1
            continue
        indent, ticks = fence["indent"], fence["ticks"]
        j = i + 1
        while j < len(lines) and not re.match(rf"^[ \t]*{ticks}\s*$", lines[j]):
            j += 1
        if j == len(lines):
            raise DocError(f"{path}:{i + 1}: a code block that is never closed")
        body = "\n".join(line[len(indent):] if line.startswith(indent) else line for line in lines[i + 1:j])
        directive = []
        before = DIRECTIVE.match(lines[i - 1]) if i else None
        if before:
            directive = shlex.split(before["words"])
        found.append(Block(path, i + 1, fence["lang"].lower(), textwrap.dedent(body) + "\n", directive))
        i = j + 1
    for k, block in enumerate(found):
        if "output" in block.directive:
            if k + 1 == len(found):
                raise DocError(f"{block.where}: 'output' but no block follows with the expected output")
            block.expected_output = found[k + 1].text
    return found


def _parse(block: Block) -> tuple[int, list[tuple[str, str]]]:
    """The expected exit code and the substitutions of a block's directive."""
    words, code, subs = list(block.directive), 0, []
    while words:
        word = words.pop(0)
        if word == "exit" and words and words[0].isdigit():
            code = int(words.pop(0))
        elif word == "output":
            pass
        elif word == "sub" and len(words) >= 2:
            old, new = words.pop(0), words.pop(0)
            if old not in block.text:
                raise DocError(f"{block.where}: sub {old!r}: the block does not contain it (a stale directive?)")
            subs.append((old, new))
        else:
            raise DocError(f"{block.where}: docs-test directive not understood at {word!r}")
    return code, subs


def _matches(expected: str, actual: str) -> bool:
    """``expected`` with ``...`` as a wildcard (within a line; a line of its own: any lines)."""
    pattern = []
    for line in expected.strip("\n").splitlines():
        if line.strip() == "...":
            pattern.append(r"(?:.*\n)*?")
        else:
            pattern.append(".*?".join(re.escape(part) for part in line.rstrip().split("...")) + r"[ \t]*\n")
    return re.fullmatch("".join(pattern), actual.strip("\n") + "\n") is not None


def run_page(path: Path, folder: Path, env: dict[str, str]) -> list[str]:
    """Run a page's blocks in ``folder``; the reasons of the blocks skipped.  A failing block raises
    DocError naming its file and line, with what it printed."""
    namespace: dict = {"__name__": "__docs__"}
    skipped = []
    for block in blocks(path):
        if block.lang not in RUNNABLE:
            if block.directive:
                raise DocError(f"{block.where}: a docs-test directive on a ```{block.lang} block, which is not run")
            continue
        if block.skip_reason is not None:
            if block.directive:
                raise DocError(f"{block.where}: a block not run cannot have a docs-test directive")
            skipped.append(f"{block.where}: {block.skip_reason}")
            continue
        code, subs = _parse(block)
        text = block.text
        for old, new in subs:
            text = text.replace(old, new)
        if block.lang == "python":
            status, output = _run_python(text, block, namespace, folder)
        else:
            result = subprocess.run(["bash", "-e", "-o", "pipefail", "-c", text], cwd=folder, env=env,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300)
            status, output = result.returncode, result.stdout
        if status != code:
            raise DocError(f"{block.where}: the ```{block.lang} block exited {status}, expected {code}:\n{output}")
        if block.expected_output is not None and not _matches(block.expected_output, output):
            raise DocError(f"{block.where}: the block printed\n{output}\nnot what the page shows:\n"
                           f"{block.expected_output}")
    return skipped


def _run_python(text: str, block: Block, namespace: dict, folder: Path) -> tuple[int, str]:
    out = io.StringIO()
    old = Path.cwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            exec(compile(text, block.where, "exec"), namespace)
        return 0, out.getvalue()
    except SystemExit as exc:
        return (exc.code if isinstance(exc.code, int) else 1), out.getvalue()
    except Exception:
        return 1, out.getvalue() + traceback.format_exc()
    finally:
        os.chdir(old)


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


@pytest.fixture(scope="session")
def docs_folder(tmp_path_factory):
    """One folder for every page's blocks: recipes/ as shipped, .venv as this environment."""
    folder = tmp_path_factory.mktemp("docs-blocks")
    shutil.copytree(ROOT / "recipes", folder / "recipes")
    (folder / ".venv").symlink_to(sys.prefix, target_is_directory=True)
    return folder, dict(_env(), MPLBACKEND="Agg")


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_code_block_of_the_page_runs(page, docs_folder, monkeypatch):
    folder, env = docs_folder
    monkeypatch.setenv("MPLBACKEND", "Agg")
    run_page(page, folder, env)


# -- the collector itself -------------------------------------------------------------------------------

def _page(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "page.md"
    path.write_text(textwrap.dedent(text))
    return path


def _env():
    return dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")


def test_a_good_page_runs_with_its_directives_and_skips(tmp_path):
    page = _page(tmp_path, """\
        # A page

        ```python
        x = 6 * 7
        ```

        Later on the same page:

        <!-- docs-test: output -->
        ```python
        print("x is", x)
        ```

        ```text
        x is 42
        ```

        - in a list item:

          <!-- docs-test: exit 3 output sub "sleep 600" "true" -->
          ```bash
          sleep 600
          echo "cosim: error: $(pwd | wc -c) bytes of folder name" >&2; exit 3
          ```

          ```
          cosim: error: ... bytes of folder name
          ```

        ```sh
        # not run by the tests: needs a Dask cluster
        false
        ```

        ```toml
        [run]
        ```
        """)
    assert [b.lang for b in blocks(page)] == ["python", "python", "text", "bash", "", "sh", "toml"]
    assert run_page(page, tmp_path, _env()) == [f"{page}:30: needs a Dask cluster"]


@pytest.mark.parametrize("body, message", [
    ("```python\nprint(r)\n```\n", r"page.md:1: the ```python block exited 1, expected 0:\n.*NameError: name 'r'"),
    ("```bash\ntrue\nfalse\necho not reached\n```\n", r"page.md:1: the ```bash block exited 1, expected 0:\n$"),
    ("```sh\ncosim no-such-command\n```\n", r"page.md:1: the ```sh block exited 2, expected 0:\n.*invalid choice"),
    ("<!-- docs-test: exit 2 -->\n```bash\ntrue\n```\n", r"exited 0, expected 2"),
    ("<!-- docs-test: output -->\n```bash\necho 41\n```\n\n```text\n42\n```\n", r"page.md:2: the block printed\n41"),
    ("<!-- docs-test: sub '--trials 10' '--trials 2' -->\n```bash\necho --trials 5\n```\n",
     r"page.md:2: sub '--trials 10': the block does not contain it"),
    ("<!-- docs-test: trials 2 -->\n```bash\ntrue\n```\n", r"page.md:2: docs-test directive not understood at 'trials'"),
    ("```bash\n# not run by the tests: \nfalse\n```\n", r"exited 1, expected 0"),   # a skip needs its reason
    ("```python\nx = 1\n", r"page.md:1: a code block that is never closed"),
])
def test_a_broken_block_fails_the_collector_naming_its_line(tmp_path, body, message):
    page = _page(tmp_path, body)
    with pytest.raises(DocError) as caught:
        run_page(page, tmp_path, _env())
    assert re.search(message, str(caught.value), re.S)


def test_the_wildcard_spans_a_line_part_or_whole_lines():
    assert _matches("a ... c\n...\nz\n", "a b b c\nx\ny\nz\n")
    assert _matches("a ... c\n", "a  c\n")
    assert not _matches("a ... c\n", "a b c\nd\n")
    assert not _matches("exit 2\n", "exit 20\n")
