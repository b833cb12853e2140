# The documentation site: `bash scripts/build-docs.sh` (mkdocs build --strict into site/).
site_name: evs — extended visual servoing
site_description: Extended visual servoing (Zhang & Cowan, 2003) with a Rust core
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /gallery/
  hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
extra_javascript:
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
plugins:
  - search
  - gallery:
      examples_dirs: docs/gallery
      gallery_dirs: docs/generated/gallery
      matplotlib_animations: false
  - mkdocstrings:
      handlers:
        python:
          paths: [python]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
nav:
  - Home: index.md
  - Derivations: derivations.md
  - User guide:
      - Sweeps: sweep.md
      - Outcomes: outcomes.md
      - The real loop: realism.md
      - General stacks: stacks.md
      - The safe law: safe_law.md
      - Figures and results to keep: figures.md
      - "Analyses: basins, sensitivity, tuning, comparison": analyses.md
  - Studies:
      - EVS against the vision-only baseline: study.md
      - IBVS against EVS in SE(3): study_se3.md
  - Gallery: generated/gallery
  - API reference: api.md
  - Developers:
      - The stack API contract: dev/stack-api.md
      - The stack SIMD engine: dev/stack-simd.md
      - Real-loop lanes: dev/real-loop-lanes.md
