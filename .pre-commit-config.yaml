# `pip install pre-commit && pre-commit install`: the linters `make lint` and CI run, before each commit.
# The hooks use the tools of the active environment (`make lint` installs them into .venv), so that the
# versions are pyproject's and no network is needed.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (the packages, as configured in pyproject.toml)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
