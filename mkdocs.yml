# The documentation site: `make docs` (mkdocs build --strict) writes it into site/.
site_name: safe-explore
use_directory_urls: false  # the built site works opened from disk (file://)
site_description: Safe online robust exploration for RL control of UAVs
docs_dir: docs
site_dir: site
strict: true
# the hook lists each package's modules on its API page (docs/api/*.md); not a page itself
hooks:
  - docs/hooks/api_submodules.py
exclude_docs: |
  hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
    - content.code.copy

nav:
  - Home: index.md
  - Getting started:
      - User guide: guide.md
      - Your own system: own_system.md
  - Tasks:
      - Quadrotor: quadrotor.md
      - F-16 altitude: f16.md
      - MAV corridor: mav_corridor.md
      - Cluttered-field MAV: cluttered_mav.md
      - Planar quadrotor with attitude: planar_quadrotor.md
      - Crazyflie in a 3-D room (rotorpy): rotorpy.md
      - Quadrotor constraints experiment: quadrotor_constraints.md
  - Methods:
      - Specification: methods.md
      - Graph methods: graphs.md
      - Hierarchy and VST: hierarchy.md
      - Vertex classification: vertex_classification.md
  - Filters:
      - Certified filter: certified.md
      - Stable-Baselines3: sb3.md
      - Reliability: reliability.md
  - Reference:
      - Project choices: choices.md
      - API:
          - api/index.md
          - safe_explore.boxes: api/boxes.md
          - safe_explore.interval: api/interval.md
          - safe_explore.geometry: api/geometry.md
          - safe_explore.io: api/io.md
          - safe_explore.spec: api/spec.md
          - safe_explore.cli: api/cli.md
          - safe_explore.models: api/models.md
          - safe_explore.perception: api/perception.md
          - safe_explore.filters: api/filters.md
          - safe_explore.filters.sherpa: api/filters_sherpa.md
          - safe_explore.filters.certified: api/filters_certified.md
          - safe_explore.filters.shields: api/filters_shields.md
          - safe_explore.filters.baselines: api/filters_baselines.md
          - safe_explore.graphs: api/graphs.md
          - safe_explore.graphs.classification: api/graphs_classification.md
          - safe_explore.agents: api/agents.md
          - safe_explore.agents.hierarchy: api/hierarchy.md
          - safe_explore.envs: api/envs.md
          - safe_explore.experiments: api/experiments.md
          - safe_explore.experiments.engine: api/experiments_engine.md

# Under --strict every warning fails the build. Links between pages (and to their anchors)
# must resolve, and every page must be in the nav. A relative link to a file outside docs/
# (../README.md, ../benchmarks/...) has no page on the site, so it is "not found": a
# warning, i.e. an error; name such files as code (`README.md`) instead of linking them.
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              # parameter types are in the signatures (or in the text: shapes, units)
              warn_missing_types: false
              warn_unknown_params: true
            filters: public
            members_order: source
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
            merge_init_into_class: true
