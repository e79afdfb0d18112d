# The user guide: .venv/bin/mkdocs build --strict (the `docs` extra); .ci/run builds it on every push.
site_name: cosim user guide
site_description: Iterative learning control on FMU co-simulation plants
docs_dir: docs
site_dir: site
repo_name: cosim

extra_css: [stylesheets/extra.css]

theme:
  name: material
  features: [navigation.sections, content.code.copy]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorial (notebook): tutorial.ipynb
  - Your own FMU: your-fmu.md
  - Multi-FMU systems and SSP: systems.md
  - Learners:
      - Choosing a learner: learners/index.md
      - Heuristic (Algorithm 1): learners/heuristic.md
      - Model inverse (Algorithm 2): learners/inverse.md
      - Quadratic and norm-optimal: learners/quadratic.md
      - Fast norm-optimal (F-NOILC): learners/fnoilc.md
      - Forgetting, decreasing gain, filtered: learners/stochastic.md
      - Estimated controlled output: learners/estimate.md
      - Constrained: learners/constrained.md
      - Gradient and Gauss-Newton: learners/gradient.md
      - Model-free gradient: learners/model-free.md
      - Basis functions: learners/basis.md
  - Will it converge? Analysis and verdict: analysis.md
  - Sweeps and Dask: sweeps.md
  - Reading the recordings: recordings.md
  - Results on disk and provenance: results.md
  - Manual iterations on a machine: manual.md
  - A machine over OPC UA: machine-opcua.md
  - Sandboxing vendor FMUs: sandbox.md
  - Reference:
      - Recipe format: recipes.md
      - Python API: api.md
      - Exit codes and troubleshooting: errors.md
      - Bundled plants and recipes: plants.md
      - Performance: performance.md
  - Paper reproductions: reproductions.md
  - Developing cosim: developing.md

# Every internal link and anchor must resolve: with --strict a warning fails the build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    not_found: warn
  links:
    not_found: warn

hooks:
  - scripts/api_docs.py        # pages generated from cosim's tables (the recipe reference, learner keys)

plugins:
  - search
  - mkdocs-jupyter:
      execute: false           # docs/tutorial.ipynb carries its outputs (tests/test_tutorial.py runs it)
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            extensions: [scripts/api_docs.py]    # numpydoc's RST markup as Markdown
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
