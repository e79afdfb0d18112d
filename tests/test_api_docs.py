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


def _public_docstrings():
    """(name, docstring) of every public module, class, function and method the API pages render."""
    import inspect

    import cosim.api
    import cosim.errors
    import cosim.fmu.plant
    import cosim.fmu.trial
    import cosim.learners
    import cosim.manual
    from cosim.learners import learner_class, registered_learners

    objects = [cosim.api, cosim.errors, cosim.manual, cosim.learners, cosim.fmu.plant.FmuPlant, cosim.fmu.trial.Trial,
               *(learner_class(n) for n in registered_learners())]
    for module in (cosim.api, cosim.errors, cosim.learners):
        objects += [v for k, v in vars(module).items() if not k.startswith("_") and (inspect.isclass(v) or
                    inspect.isfunction(v)) and v.__module__.startswith("cosim")]
    for obj in list(objects):
        if inspect.isclass(obj):
            objects += [v for k, v in vars(obj).items() if not k.startswith("_") and inspect.isfunction(v)]
    for obj in objects:
        if obj.__doc__:
            yield getattr(obj, "__qualname__", obj.__name__), inspect.cleandoc(obj.__doc__)


def test_every_public_docstring_converts_without_rst_left_over():
    seen = 0
    for name, doc in _public_docstrings():
        seen += 1
        text = api_docs.rst_to_markdown(doc)
        assert not api_docs._ROLE.search(text), f"{name}: an RST role left"
        assert not any(line.rstrip().endswith("::") for line in text.splitlines()), f"{name}: '::' left"
        assert "====  " not in text, f"{name}: an RST table left"
    assert seen > 60


def test_mkdocstrings_runs_the_conversion_on_what_griffe_reads(tmp_path):
    import griffe      # the docs extra's (mkdocstrings-python)

    (tmp_path / "demo.py").write_text('def f():\n    """Sum ``x``, as :func:`g` does::\n\n        y = x + 1\n\n    Then return.\n    """\n')
    demo = griffe.load("demo", search_paths=[tmp_path], extensions=griffe.load_extensions(api_docs.RstToMarkdown))
    assert demo["f"].docstring.value == "Sum ``x``, as `g` does:\n\n```text\ny = x + 1\n```\n\nThen return."
