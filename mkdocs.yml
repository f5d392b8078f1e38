site_name: evopt
site_description: Energy requirement prediction and charging-station scheduling for electric vehicles
docs_dir: docs
nav:
  - Home: index.md
  - Drivetrain: drivetrain.md
  - Real cars and real trips: real-data.md
  - Estimation: estimation.md
  - Station schedule: station.md
  - Charging queue: queue.md
  - Scenarios and the CLI: scenarios.md
  - HTTP service: service.md
  - Inputs and errors: inputs.md
  - Nomenclature: nomenclature.md
  - Dependencies: dependencies.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
