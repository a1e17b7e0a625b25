site_name: PUBA
site_description: Physically plausible animation of the human upper body from a single image
docs_dir: docs
exclude_docs: |
  snippets/
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environments:
      - Puba-Reach-v0: envs/reach.md
      - Puba-Track-v0: envs/track.md
  - Dynamics models: dynamics.md
  - Training data: data.md
  - Agents: agents.md
  - Scaling out on Ray: ray.md
  - Animate a photo: animate.md
  - Studio: studio.md
  - Benchmarks: benchmarks.md
  - Works with: works-with.md
  - API reference: api.md
  - Changelog: changelog.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 3
