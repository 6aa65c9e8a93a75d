site_name: slidejax
site_description: Differentiable planning of initial velocities for free sliding objects (Li & Payandeh), in JAX
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

# docs/notebooks and docs/results are relative symlinks to ../notebooks and
# ../benchmarks/results: the notebooks and the benchmark results are rendered where they live.
exclude_docs: |
  _griffe/
  notebooks/execute.py
  notebooks/.ipynb_checkpoints/

validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocs-jupyter:
      # the notebooks are committed with their outputs (notebooks/execute.py); render those
      execute: false
      include: ["*.ipynb"]
      include_source: true
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/_griffe/markdown_docstrings.py:MarkdownDocstrings
            # the docstrings are Markdown (**Arguments:** / **Returns:** lists), not Google or NumPy
            docstring_style: null
            show_source: false
            show_bases: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_labels: false
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            line_length: 88
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guide:
      - The model and its conventions: model.md
      - Friction models: friction.md
      - Planning: planning.md
      - Batches and performance: batches.md
      - Dask clusters: dask.md
      - Command line and files: cli.md
      - Research tools: research.md
      - Gradients over batches: gradients.md
      - Strikes: strikes.md
      - Bodies with thickness: thick-bodies.md
  - Notebooks:
      - Reproducing the paper: notebooks/01_reproduce_paper.ipynb
      - Broyden vs exact Newton: notebooks/02_broyden_vs_exact.ipynb
      - Batch planning: notebooks/03_batch_planning.ipynb
      - System identification: notebooks/04_system_identification.ipynb
      - Robust planning: notebooks/05_robust_planning.ipynb
      - Limit surfaces and identification: notebooks/06_limit_surfaces_and_identification.ipynb
      - Gradients over batches: notebooks/07_batch_gradients.ipynb
      - Bodies with thickness: notebooks/08_thick_bodies.ipynb
  - Design notes: design-notes.md
  - Benchmark results:
      - results/batch_throughput.md
      - results/dask_scaling.md
      - results/dask_client_memory.md
      - results/landing_check.md
      - results/cli_latency.md
      - results/friction_accuracy.md
      - results/broyden_vs_exact.md
      - results/limit_surface_vs_exact.md
      - results/grid_identification.md
      - results/grid_identification_15_trials.md
      - results/batch_gradients.md
      - results/drake_crosscheck.md
      - results/load_transfer_throughput.md
  - API reference:
      - api/index.md
      - Bodies: api/bodies.md
      - Friction: api/friction.md
      - Simulation: api/simulation.md
      - Planning: api/planning.md
      - Batches: api/batches.md
      - Research tools: api/research.md
      - Strikes: api/strikes.md
      - Files: api/files.md
      - Plotting: api/plot.md
