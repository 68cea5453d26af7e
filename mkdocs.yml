# The guide's pages (docs/) and the API reference built from the docstrings:
#   mkdocs serve                  # browse it locally
#   mkdocs build --strict         # write it to site/ (tests/test_api_docs.py runs this)
site_name: snakejax
site_description: A differentiable, batched JAX simulator of a hinged worm learning to crawl.
docs_dir: docs
exclude_docs: |
  api/*.py
site_dir: site
strict: true
validation:
  links:
    anchors: warn  # a link to a missing heading fails the strict build
use_directory_urls: false  # pages sit beside img/ and data/, so the pages' relative links work here and on GitHub

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/api/sphinx_roles.py:SphinxRoles  # Sphinx roles (:class:`X`) shown as code spans
            docstring_style: google
            docstring_options:
              # the docstrings describe several parameters in one entry ("system, dt, n_steps: ...")
              # and leave types to the annotations
              warn_unknown_params: false
              warn_missing_types: false
            show_submodules: true
            show_source: false
            show_root_heading: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
            filters: ["!^_"]

nav:
  - Home: index.md
  - Guide:
      - Results: results.md
      - Witnesses: witnesses.md
      - Physics: physics.md
      - Performance: performance.md
      - The 3D view: view.md
      - Commands: cli.md
      - Sweeps: sweeps.md
      - Cluster: cluster.md
      - Development: development.md
  - API reference:
      - snakejax: api/snakejax.md
      - snakejax.model: api/model.md
      - snakejax.physics: api/physics.md
      - snakejax.control: api/control.md
      - snakejax.task: api/task.md
      - snakejax.engine: api/engine.md
      - snakejax.search: api/search.md
      - snakejax.witness: api/witness.md
      - snakejax.viz: api/viz.md
      - snakejax.run: api/run.md
