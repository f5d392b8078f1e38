site_name: evopt
site_description: Energy requirement prediction and charging-station scheduling for electric vehicles
docs_dir: docs
strict: true
validation:
  links:
    anchors: warn
    unrecognized_links: warn
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      primary: teal
nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Drivetrain: drivetrain.md
  - Real cars and real trips: real-data.md
  - Estimation: estimation.md
  - Energy demand: demand.md
  - Station schedule: station.md
  - Policies: policies.md
  - Sessions and predictions: sessions.md
  - Charging queue: queue.md
  - Scenarios and the CLI: scenarios.md
  - HTTP service: service.md
  - Live station (REST, OCPP): live.md
  - Fleets and cities (Dask): fleet.md
  - Inputs and errors: inputs.md
  - Problem zoo: zoo.md
  - Validation: validation.md
  - Gallery: gallery.md
  - API reference: api.md
  - Nomenclature: nomenclature.md
  - Dependencies: dependencies.md
hooks:
  - tools/mkdocs_hooks.py
plugins:
  - search
  - markdown-exec
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
            filters: ["!^_"]
            heading_level: 3
markdown_extensions:
  - tables
  - admonition
  - pymdownx.superfences:
      custom_fences:
        - name: python
          class: python
          validator: !!python/name:markdown_exec.validator
          format: !!python/name:markdown_exec.formatter
  - toc:
      permalink: true
