# The documentation site: `pip install -e ".[docs]"`, then `mkdocs serve` (or `mkdocs build --strict`, as .ci/run).
# The env's reference tables are generated from the code at build time by docs/hooks.py (markers `<!-- table: ... -->`).
site_name: formation_env
site_description: Decentralised leader-follower quadrotor formation flight as a PettingZoo env, with the paper's NMPC
  controllers as reference policies
docs_dir: docs
exclude_docs: |
  hooks.py
  __pycache__/
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
      toc_depth: 3
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs, .]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - The environment:
      - parallel_env: environment.md
      - vector_env: vector-env.md
      - Scenarios and conditions: scenarios.md
  - Controllers:
      - Overview and PD baseline: controllers.md
      - NMPC and its region of attraction: nmpc.md
      - PPO (stable-baselines3): ppo.md
      - RLlib: rllib.md
      - TorchRL and BenchMARL: torchrl.md
      - Imitation of the NMPC: imitation.md
  - Evaluation:
      - Comparisons with uncertainty: evaluation.md
      - Robustness suite: robustness-suite.md
  - Results:
      - "The paper's section 5": paper.md
      - Robustness suite results: suite-results.md
      - Training seeds: training-seeds.md
      - Benchmarks: benchmarks.md
      - "Suite run (raw output)": suite/suite.md
      - "Nominal seed set, evaluate (raw output)": seeds/nominal-evaluate/table.md
      - "Nominal seed set, suite (raw output)": seeds/nominal-suite/suite.md
      - "Robust seed set, evaluate (raw output)": seeds/robust-evaluate/table.md
      - "Robust seed set, suite (raw output)": seeds/robust-suite/suite.md
      - "formation-env paper (raw output)": figures/results.md
  - Reference:
      - Project layout: layout.md
      - "API: formation_env": api/formation_env.md
      - "API: baselines": api/baselines.md
      - Changelog: changelog.md
