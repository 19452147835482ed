site_name: curvao
site_description: >-
  Curvature-wavefront-sensor adaptive-optics simulation pipeline: a reproduction of
  Kellerer, Chun & Ftaclas, "Automatic sensitivity-adjustment for a curvature sensor".
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  extensions/
  gen_ref_pages.py
  gen_published_figures.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: readthedocs

markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - fenced_code

nav:
  - Overview: index.md
  - Getting started: getting-started.md
  - Tutorial: tutorial/tutorial.ipynb
  - Configuration: configuration.md
  - Configuration reference: config-reference.md
  - Physics choices: physics.md
  - Data products: data-products.md
  - Reproduction: reproduction.md
  - Magnitude scan: magnitude_scan.md
  - Calibrating an instrument: calibration.md
  - Store integrity: integrity.md
  - Published runs: publishing.md
  - Running on a cluster: cluster.md
  - SLURM: slurm.md
  - Performance: performance.md
  - Package layout: layout.md
  - Contributing: contributing.md
  - API reference: reference/

plugins:
  - search
  # the tutorial notebook is executed on every build: an error in it fails the build
  - mkdocs-jupyter:
      execute: true
      allow_errors: false
      include_source: true
      include: ["tutorial/*.ipynb"]
  - gen-files:
      scripts:
        - docs/gen_ref_pages.py
        - docs/gen_published_figures.py
  - literate-nav:
      nav_file: SUMMARY.md
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/extensions/sphinx_roles.py:SphinxRoles
            scoped_crossrefs: true
            show_if_no_docstring: true
            filters: ["!^_[^_]", "!^__all__$"]
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
