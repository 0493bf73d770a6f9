site_name: sb3-aif
site_description: Active inference and control as hybrid inference for Stable-Baselines3 and TorchRL
repo_url: https://github.com/sb3-aif/sb3-aif
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Algorithms:
      - AIF: algorithms/aif.md
      - CHI: algorithms/chi.md
      - DiscreteAIF: algorithms/discrete_aif.md
      - TorchRL modules: algorithms/torchrl.md
  - Systems:
      - Hybrid predictive coding: systems/hybrid_predictive_coding.md
      - Information sampling: systems/information_sampling.md
  - Guides:
      - Installation: guides/installation.md
      - Tasks: guides/tasks.md
      - Logging and TensorBoard: guides/logging.md
      - RL Baselines3 Zoo: guides/zoo.md
      - Performance: guides/performance.md
      - Benchmarks: guides/benchmarks.md
      - Standard benchmarks: guides/standard_benchmarks.md
      - Design: guides/design.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
not_in_nav: |
  /results/**
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
