"""The API reference renders cosim's numpydoc docstrings as Markdown: no literal backticks, no RST markup.

scripts/api_docs.py's ``rst_to_markdown`` is the griffe extension mkdocstrings runs on every
docstring (mkdocs.yml); Python-Markdown, mkdocs' renderer, turns the result into the page.
"""

import importlib.util
from pathlib import Path

import markdown    # the docs extra's (mkdocs)

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("api_docs", ROOT / "scripts" / "api_docs.py")
api_docs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(api_docs)


def html(text: str) -> str:
    return markdown.markdown(api_docs.rst_to_markdown(text), extensions=["tables", "fenced_code"])


def test_double_backticks_render_as_code_not_as_backticks():
    page = html("The ``q_order`` of ``Qbar``, see :func:`cosim.api.run` and :class:`~cosim.learners.Problem`.")
    assert page == ("<p>The <code>q_order</code> of <code>Qbar</code>, see <code>cosim.api.run</code> and "
                    "<code>cosim.learners.Problem</code>.</p>")


def test_a_literal_block_becomes_a_code_block_and_its_paragraph_keeps_a_colon():
    text = "Update law, per channel::\n\n    u_{k+1} = Q (u_k + kappa e_k)\n      continued\n\nAfter it."
    assert api_docs.rst_to_markdown(text) == ("Update law, per channel:\n\n```text\nu_{k+1} = Q (u_k + kappa e_k)\n"
                                              "  continued\n```\n\nAfter it.")
    page = html(text)
    assert "<pre><code" in page and "u_{k+1} = Q (u_k + kappa e_k)\n  continued" in page and "::" not in page


def test_a_simple_rst_table_becomes_a_table():
    text = "Codes:\n\n====  =======\ncode  meaning\n====  =======\n0     done\n2     a user error\n====  =======\n"
    page = html(text)
    assert "<table>" in page and "<th>code</th>" in page and "<td>a user error</td>" in page and "====" not in page


def test_every_public_docstring_converts_without_rst_left_over():
    import griffe      # the docs extra's (mkdocstrings-python)

    modules = griffe.load("cosim", extensions=griffe.load_extensions(api_docs.RstToMarkdown),
                          resolve_aliases=False, docstring_parser="numpy")
    seen = 0
    stack = [modules]
    while stack:
        obj = stack.pop()
        if obj.is_alias:
            continue
        if obj.docstring is not None:
            seen += 1
            text = obj.docstring.value
            assert not api_docs._ROLE.search(text), f"{obj.path}: an RST role left"
            assert not any(line.rstrip().endswith("::") for line in text.splitlines()), f"{obj.path}: '::' left"
            assert "====  " not in text, f"{obj.path}: an RST table left"
        stack.extend(m for m in obj.members.values() if not m.is_alias)
    assert seen > 300
