site_name: genfilter
site_description: Simulation-based nonlinear filtering with generative models
docs_dir: docs
site_dir: site
strict: true
copyright: Copyright &copy; 2026 genfilter developers, MIT licence

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

exclude_docs: |
  hooks/

hooks:
  - docs/hooks/genfilter_docs.py

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - footnotes
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
            heading_level: 2

validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Examples:
      - examples/index.md
      - Quick start: examples/quick-start.md
      - Your own model: examples/own-model.md
      - Your own data: examples/own-data.md
      - Your own filter: examples/own-filter.md
      - A sweep to pandas: examples/sweep-to-pandas.md
      - Dask: examples/dask.md
  - User guide:
      - Models: guide/models.md
      - Filters:
          - guide/filters/index.md
          - EnKF: guide/filters/enkf.md
          - ETKF: guide/filters/etkf.md
          - LETKF: guide/filters/letkf.md
          - SIR: guide/filters/sir.md
          - OTF: guide/filters/otf.md
          - KRF: guide/filters/krf.md
          - FMF: guide/filters/fmf.md
          - SIF-ODE: guide/filters/sif-ode.md
          - SIF-SDE: guide/filters/sif-sde.md
          - SBF: guide/filters/sbf.md
          - Add a filter: guide/filters/add.md
      - Metric, reference and floor: guide/metric.md
      - Running many experiments: guide/experiments.md
      - Tuning and presets: guide/tuning.md
      - Scaling out: guide/scaling.md
      - Your own data: guide/own-data.md
      - Numerics, devices, errors: guide/numerics.md
  - Reference:
      - Command line: reference/cli.md
      - Python API:
          - reference/api/index.md
          - run and assimilate: reference/api/run.md
          - Models: reference/api/models.md
          - Filters: reference/api/filters.md
          - Metrics: reference/api/metrics.md
          - Experiments: reference/api/experiment.md
          - References and static problems: reference/api/reference.md
  - Algorithms: algorithms.md
  - Benchmarks:
      - benchmarks.md
      - Quick reproduction of §IV: results/quick/RESULTS.md
      - §IV at the paper's sizes (in progress): results/paper/RESULTS.md
  - Notes:
      - notes/index.md
      - The size rule: notes/size-rule.md
      - Lorenz-63 across ensemble sizes: notes/lorenz63.md
      - KRF at small N: notes/krf-small-n.md
      - Few pairs for many inputs: notes/few-pairs.md
      - Dimension at N = 10⁴: notes/dimension.md
      - The quadratic cycle at n = 10: notes/quadratic-cycle.md
      - Gaussian posteriors: notes/gaussian.md
      - Static problems: notes/static-problems.md
      - Budget levels: notes/budget.md
      - Learned filters on the standard configurations: notes/standard-configurations.md
      - Tuning results: notes/tuning-results.md
  - Changelog: changelog.md
