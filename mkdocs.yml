site_name: IHMPC rotary pendulum
site_description: A stabilizing infinite-horizon MPC for rotary inverted pendulums, as FMI 2.0 co-simulation FMUs
docs_dir: docs
site_dir: site
strict: true
theme:
  name: mkdocs
exclude_docs: |
  generate.py
  studies/*.json
  studies/*.csv
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - attr_list
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - User guide:
      - Tutorial: tutorial.md
      - FMI tools: fmi-tools.md
      - Co-simulation: cosim.md
      - Bridge: bridge.md
      - Studies: studies.md
      - Results: results.md
  - Design:
      - Architecture: architecture.md
      - Controller: controller.md
      - Controller FMUs: controller_fmu.md
      - FMI glue: fmukit.md
      - Native build: build.md
  - Reference:
      - FMU variables: reference/variables.md
      - CLI: reference/cli.md
      - File formats: reference/formats.md
      - Bridge protocol: reference/protocol.md
      - Python API: reference/api.md
  - Study pages:
      - Baselines: studies/controllers.md
      - Domain of attraction: studies/domain.md
      - Figure 7: studies/figure7.md
      - Moves: studies/moves.md
      - Rig grade: studies/rig_grade.md
      - Robustness: studies/robust.md
      - Robustness map: studies/robustness_map.md
      - Tuning: studies/tuning.md
