# The same tools and versions as `make lint` (installed by `pip install -e '.[dev]'`):
#   pre-commit install   # then every commit runs them on the files it changes
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude --check
        language: system
        types: [python]
      - id: mypy
        name: mypy (modules in pyproject.toml [tool.mypy] files)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
