# pre-commit install   (then ruff and ruff-format run on the staged files of every commit)
# pre-commit run --all-files
# The hooks use the ruff installed by `pip install -e '.[dev]'` (language: system): the same version and
# the settings of pyproject.toml, and no download when a hook runs.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
