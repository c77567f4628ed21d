# pre-commit (https://pre-commit.com): `pip install pre-commit && pre-commit install` once, then the
# hooks run on every commit. CI does not use it (CI has no network for hook repositories): .ci/run
# runs the same ruff and mypy checks from the project's own environment.
ci:
  autofix_commit_msg: "style: pre-commit fixes"
  autoupdate_commit_msg: "chore: update pre-commit hooks"
  autoupdate_schedule: "monthly"

repos:
  - repo: https://github.com/pre-commit/pre-commit-hooks
    rev: v6.0.0
    hooks:
      - id: check-added-large-files
        args: ["--maxkb=2000"]
      - id: check-case-conflict
      - id: check-merge-conflict
      - id: check-toml
      - id: check-yaml
      - id: end-of-file-fixer
        exclude: ^(data|tests/data)/
      - id: mixed-line-ending
      - id: trailing-whitespace
        exclude: ^(data|tests/data)/

  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.5
    hooks:
      - id: ruff-check
        args: ["--fix", "--show-fixes"]
      - id: ruff-format

  - repo: https://github.com/pre-commit/mirrors-mypy
    rev: v2.4.1
    hooks:
      - id: mypy
        files: ^(pipelines|schemas)/
        args: []
        additional_dependencies:
          - numpy>=2.2
          - polars>=1.35
          - dataframely>=1.10
          - jinja2>=3.1
          - rich>=13
          - prefect>=3.4,<4

  - repo: https://github.com/codespell-project/codespell
    rev: v2.4.1
    hooks:
      - id: codespell
        exclude: ^(data|tests/data)/

  - repo: https://github.com/pre-commit/pygrep-hooks
    rev: v1.10.0
    hooks:
      - id: rst-backticks
      - id: rst-directive-colons
      - id: rst-inline-touching-normal
