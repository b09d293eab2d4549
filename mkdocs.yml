site_name: jaxest
site_description: Differentiable, batched state estimation for biped robot logs, in JAX
repo_name: jaxest
docs_dir: docs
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
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
nav:
  - Home: index.md
  - The log contract: LOG_FORMAT.md
  - Architecture: architecture.md
  - The estimator: estimator.md
  - The Python API: api.md
  - Logs, ROS bags and outputs: logs.md
  - Bring your own robot: bring_your_own_robot.md
  - Command line and simulator: cli.md
  - Tuning: tuning.md
  - Notebooks: notebooks.md
  - What the tests show: testing.md
  - Performance: performance.md
  - API reference:
      - jaxest.core: reference/core.md
      - jaxest.biped: reference/biped.md
      - jaxest.sim: reference/sim.md
      - Logs and outputs: reference/logs.md
      - Pipeline and tables: reference/pipeline.md
      - tuning: reference/tuning.md
