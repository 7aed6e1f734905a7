site_name: tiltcas
site_description: Tilt-rotor gait analysis and control with CasADi
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
hooks:
  - docs/hooks/cli_reference.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
nav:
  - Getting started: index.md
  - Theory: theory.md
  - Invertibility conditions: conditions.md
  - Stability criterion: stability.md
  - Gait sweeps: sweeps.md
  - Over-actuated comparison: overactuated.md
  - Allocation (cbf-qp): allocation.md
  - Code generation: codegen.md
  - Reproduction report: reproduction.md
  - Errata: errata.md
  - CLI reference: cli.md
  - Python API: api.md
  - Benchmarks: benchmarks.md
