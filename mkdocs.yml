# The documentation site: `make docs` builds it into site/ (tests/docs builds it with --strict).
site_name: ITERS Studio
site_description: Iterative reward shaping from human feedback, as a web app and a service
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false

theme:
  name: material
  font: false          # no web fonts fetched when the site is read offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

hooks:
  - scripts/docs_pages.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [backend/src, worker/src]
          options:
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            docstring_style: sphinx
            show_signature_annotations: true
            separate_signature: false
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
  - pymdownx.details
  - pymdownx.keys

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - The ITERS loop: concepts/loop.md
      - Explanations: concepts/explanations.md
      - The rule language: concepts/rules.md
      - Simulated users: concepts/simulated-users.md
      - Run parameters: concepts/run-parameters.md
      - Branches and the augmentation preview: concepts/branches.md
  - Scripted feedback: scripted-feedback.md
  - Your own environment: plugins.md
  - REST API:
      - Overview: rest-api.md
      - Reference: reference/rest-api.md
  - Artifacts: artifacts.md
  - Deployment and scaling out: deployment.md
  - Configuration: configuration.md
  - Python API: reference/python.md
  - Benchmarks:
      - Running the benchmarks: benchmarks/index.md
      - Results: benchmarks/results.md
      - Reproducing the paper: reproduction.md
  - Studies:
      - studies/index.md
      - studies/b0-windows.md
      - studies/rule-scope.md
      - studies/inventory-user.md
      - studies/rs-refit.md
      - studies/rs-input-scaling.md
      - studies/relabel.md
      - studies/adam-foreach.md
      - studies/highway-marks.md
  - Architecture: ARCHITECTURE.md
  - Contributing: contributing.md
