# The documentation site: `pip install -e '.[docs]'`, then `.venv/bin/mkdocs serve`
# (http://127.0.0.1:8000) or `.venv/bin/mkdocs build --strict` (into site/).
site_name: hvfc_viewer
site_description: >-
  Hybrid vision-force control with nullspace compliance for a simulated Franka Panda,
  served to the browser.
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false          # no web fonts fetched: the site works offline
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.suggest
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: light mode

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Use it:
      - The page: page.md
      - Scenarios: scenarios.md
      - Headless runs: headless.md
      - Sweeps: sweeps.md
      - Records and replay: records.md
      - Examples: examples.md
      - Running on a real Franka: franka.md
  - What it shows:
      - The paper's experiments: experiments.md
      - The experiments' report: figures/report/report.md
      - The Case 1 map: figures/report/case1_map/map.md
      - The extended law: extended.md
      - Stability: stability.md
      - Safety: safety.md
      - Sensors and faults: sensors.md
      - Benchmarks: benchmarks.md
  - Inside:
      - Architecture: architecture.md
      - Conventions and choices: conventions.md
      - Writing your own law: own-law.md
      - API reference:
          - Overview: reference/index.md
          - Scenarios and runs (sim): reference/sim.md
          - The control law (control): reference/control.md
          - The rig (rig): reference/rig.md
          - Studies (study): reference/study.md
          - The page (app): reference/app.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null      # the docstrings are prose, not a section format
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:            # --8<-- "examples/01_headless_run.py" in docs/examples.md
      base_path: [!relative $config_dir]
      check_paths: true           # a missing file fails the build

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
