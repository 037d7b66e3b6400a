site_name: dcwm
site_description: Discrete Codebook World Models for robot manipulation — collect, pretrain, fine-tune, evaluate, share, sweep.
repo_url: https://github.com/dcwm/dcwm
repo_name: dcwm/dcwm
edit_uri: edit/main/docs/
docs_dir: docs
exclude_docs: |
  *.py
  __pycache__/

theme:
  name: material
  font: false            # no Google Fonts: the site works offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 3

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - mkdocs-click

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Quick start: quickstart.md
  - Results:
      - Overview: results/index.md
      - Weak data: results/weak.md
      - Expert-rich data: results/expert.md
      - Many tasks: results/many-tasks.md
  - Guides:
      - Collect: guide/collect.md
      - Dataset format: guide/dataset-format.md
      - Sharing datasets: guide/sharing-datasets.md
      - Sharing agents: guide/sharing-agents.md
      - Pretrain: guide/pretrain.md
      - Recipes and presets: guide/recipes.md
      - Fine-tune and evaluate: guide/finetune-evaluate.md
      - Inspect what the model predicted: guide/inspect.md
      - Sweep:
          - guide/sweep.md
          - Does planning help on weak data?: guide/planning-on-weak-data.md
  - Known limitations: known-limitations.md
  - Reference:
      - CLI: reference/cli.md
      - Python API: reference/python-api.md
      - Agent and planner settings: reference/settings.md
  - Architecture and layout: architecture.md
