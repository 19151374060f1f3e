# The documentation site: `pip install -e ".[docs]"`, then `mkdocs serve` (live) or
# `mkdocs build --strict` (what CI runs). Nothing is fetched at build or view time:
# no web fonts (theme.font: false), no external JavaScript or CSS.
site_name: coplay
site_description: >-
  The collaborative maze of "Real-World Human-Robot Collaborative Reinforcement Learning":
  a PettingZoo env on MuJoCo, partners, TorchRL SAC trainers, the paper's analysis and the lab.
docs_dir: docs
strict: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.highlight
    - content.code.copy

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

nav:
  - Home: index.md
  - The environment and its rules: environment.md
  - Partners: partners.md
  - Training: training.md
  - The benchmark:
      - Tasks, eval-v1 and baselines: benchmark.md
      - Evaluating an agent: evaluation.md
      - Using coplay from other libraries: examples.md
  - Analysis:
      - Test-drive, cross-play, curves, report: analysis.md
      - The study: study.md
  - The browser seat: serve.md
  - Running an online study: online-study.md
  - The lab:
      - UR10, OptiTrack and a live session: lab.md
      - Safety checks: lab-safety.md
      - Testing without a robot: lab-testing.md
  - Physics validation: physics.md
  - Fitting the simulation: fit-sim.md
  - Many mazes at once: vector.md
  - Speed and benchmarks: speed.md
  - Architecture: architecture.md
  - Specification: spec.md
  - API reference:
      - api/index.md
      - coplay: api/coplay.md
      - coplay.env: api/env.md
      - coplay.core.config: api/config.md
      - coplay.play.partner: api/partner.md
      - coplay.play: api/play.md
      - coplay.play.recording: api/recording.md
      - coplay.play.single_seat: api/single_seat.md
      - coplay.tasks: api/tasks.md
      - coplay.vector: api/vector.md
      - partners: api/partners.md
      - trainers: api/trainers.md
      - coplay.benchmark: api/benchmark.md
      - coplay.analysis: api/analysis.md
      - coplay.hardware and coplay.lab: api/hardware.md
      - coplay.web and coplay.live: api/web.md
