site_name: coop-auv
site_description: Cooperative localization of AUVs from acoustic time-of-flight with MHE, as a PettingZoo environment
repo_name: coop-auv
docs_dir: docs
strict: true
exclude_docs: |
  *.py
  results/*.json
  results/*.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
  - pymdownx.arithmatex:
      generic: true

extra_javascript:
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environment manual: environment.md
  - Estimators: estimators.md
  - Training and evaluation: training.md
  - Geometry and information: diagnostics.md
  - Scaling out with Ray: rllib.md
  - Datasets and offline replay: datasets.md
  - Benchmarks: benchmarks.md
  - Results: results.md
  - Known limitations: limitations.md
  - Testing: testing.md
  - Changelog: changelog.md
  - API reference:
      - Environment: reference/environment.md
      - Estimators: reference/estimators.md
      - Agents: reference/agents.md
