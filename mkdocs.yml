# The documentation site: `make docs` (mkdocs build --strict: a warning fails the build) writes site/.
site_name: slide-safefilters
site_description: Safety filters for human-robot interaction, and a reproduction of SLIDE
docs_dir: docs
site_dir: site
strict: true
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
  - pymdownx.snippets:
      base_path: ["."]  # the repository root: pages include the examples' source
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  links:
    not_found: warn
    anchors: warn
nav:
  - Home: index.md
  - Installation: install.md
  - Quick start: quickstart.md
  - Safety filters: filters.md
  - Bring your own robot: bring-your-own-robot.md
  - Command line: cli.md
  - Results and their uncertainty: analysis.md
  - Reproduction report: reproduction.md
  - Architecture: architecture.md
  - Research log: research-log.md
  - API reference:
      - safefilters: api/safefilters.md
      - slide: api/slide.md
      - comparisons: api/comparisons.md
