# pre-commit (https://pre-commit.com): `pip install pre-commit && pre-commit install` runs
# these at each commit, the checks of `make lint` with the tools of the project's venv
# (`make test` or `make check` creates .venv/), so the versions are the ones CI uses.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(gateway|design|bench|tests|docs|examples)/
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(gateway|design)/
      - id: mypy
        name: mypy (gateway, design)
        entry: .venv/bin/mypy
        language: system
        types_or: [python, pyi]
        files: ^(gateway|design)/
        pass_filenames: false  # the whole packages, as configured in pyproject.toml
