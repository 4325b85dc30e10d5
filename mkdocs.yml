site_name: jaxpush
site_description: Real-time planar pose estimation of pushed objects from touch and vision, in JAX
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: sphinx
            heading_level: 3

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guide:
      - Estimators: guide/estimators.md
      - Noise models and parameters: guide/noise-models.md
      - Health: guide/health.md
      - Bad input: guide/bad-input.md
      - Calibration: guide/calibration.md
      - Learning through the smoother: guide/learning.md
      - Simulated and recorded logs: guide/logs.md
      - Your own robot's logs: guide/mcap.md
      - A camera instead of tag poses: guide/camera.md
      - Running it live: guide/live.md
  - API reference: api.md
  - Design: design.md
  - Findings: findings.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - Log format: log-format.md
  - Wire format: wire.md
