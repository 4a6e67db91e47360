# The docs site: `make docs` builds it into site/, `make test-docs` (part of `make test`)
# builds it with --strict so that a broken link, anchor or docstring reference fails.
site_name: platoon_env
site_description: >-
  Jond's predecessor-following vehicle platoon differential game as a PettingZoo/Gymnasium
  multi-agent RL environment, with exact dynamics and game-theoretic baselines
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  # docs/index.md includes README.md, so the README stays the one source of the home page
  # (relative links are rewritten from the repository root to docs/)
  - include-markdown
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # the docstrings document related arguments together ("a, b: ..."), which
            # Google style does not parse; everything else griffe finds still fails --strict
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - User guide:
      - The model: model.md
      - The environment: env.md
      - Baselines: baselines.md
      - Information structures: information.md
      - Collision avoidance: collision_avoidance.md
      - Reinforcement learning: rl.md
      - Other frameworks: frameworks.md
      - JAX: jax.md
      - Benchmark: benchmark.md
      - Reproduction report: reproduction.md
      - Reliability: reliability.md
  - API reference:
      - platoon_env: api/index.md
      - core: api/core.md
      - envs: api/envs.md
      - analysis: api/analysis.md
      - baselines: api/baselines.md
      - rl: api/rl.md
      - zoo: api/zoo.md
      - frameworks: api/frameworks.md
      - reports: api/reports.md
      - bench: api/bench.md
      - cli: api/cli.md
      - jax: api/jax.md
  - Contributors:
      - Architecture: dev/architecture.md
      - Testing: dev/testing.md
      - Benchmark methods: dev/benchmark.md
      - Mutation testing: dev/mutation.md
