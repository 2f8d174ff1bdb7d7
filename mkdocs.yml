# Documentation site: `mkdocs build --strict` (run by scripts/test.sh); `mkdocs serve` to preview.
# Needs the `docs` extra (pip install -e ".[docs]"). tests/test_docs.py checks that every
# docs/*.md page is listed in `nav` below.
site_name: magwarp
site_description: RL wall-climbing controllers for quadrupeds with electropermanent-magnet feet (Warp + Newton)
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Model:
      - Robot: robot.md
      - Adhesion: adhesion.md
      - Curriculum: curriculum.md
      - Rewards: rewards.md
      - Observations: observations.md
      - Environment: env.md
  - Training and evaluation:
      - Learning: learning.md
      - Training: training.md
      - Evaluation: evaluation.md
      - Performance: performance.md
      - Results: results.md
  - Reference:
      - CLI: cli.md
      - Configuration keys: config.md
      - Kernels API: api.md
  - Beyond the paper:
      - MPC baseline: mpc.md
      - Export and deploy: export.md
      - USD scenes and recordings: usd.md
      - Distributed training: distributed.md
      - Differentiable adhesion: differentiable.md
  - Examples: examples.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # kernels/ is installed as magwarp.kernels through a package-dir mapping that
          # griffe cannot follow, so the API is read statically from the source folder
          # under its folder name, `kernels` (no import, no warp needed to build).
          paths: [.]
          options:
            docstring_style: google
            # the kernels' docstrings document related arrays together ("q, qd: ..."),
            # which griffe would report as unknown parameters
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3
