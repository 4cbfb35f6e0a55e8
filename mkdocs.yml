site_name: torchplan
site_description: Batched task-priority motion planning of underactuated systems in PyTorch
docs_dir: docs
site_dir: build/site  # ignored by git (/build/)
strict: true
not_in_nav: |
  figures/montecarlo/summary.md
exclude_docs: |
  api/griffe_roles.py
  docblocks/
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Notes:
      - The method and the ship model: method.md
      - Architecture: architecture.md
      - Integration backends: backends.md
      - Command line: cli.md
      - Reproducing the paper: paper_reproduction.md
      - Benchmarks: benchmarks.md
      - Monte Carlo, datasets, warm start: montecarlo.md
      - Step rules (fixed vs adaptive): step_rules.md
      - Beyond the paper: beyond_the_paper.md
      - Constraints (feasibility oracle): constraints.md
      - Reliability: reliability.md
      - Sensitivities and differentiable plans: sensitivity.md
  - API reference:
      - Overview: api/index.md
      - Planner and results: api/planner.md
      - Tasks: api/tasks.md
      - Constraints: api/constraints.md
      - Systems: api/systems.md
      - Bases: api/basis.md
      - Integration: api/integrate.md
      - Jacobians and linear algebra: api/jacobian.md
      - Metrics: api/metrics.md
      - Ship experiment: api/ship.md
      - Studies: api/studies.md
      - Command line: api/cli.md
      - Testing support: api/testing.md
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/api/griffe_roles.py:SphinxRoles
            docstring_style: numpy
            docstring_options:
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_if_no_docstring: true
            heading_level: 2
