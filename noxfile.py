#!/usr/bin/env python3
# /// script
# dependencies = ["nox>=2025.2.9"]
# ///
"""Task runner (nox): the checks of .ci/run, each session in a fresh virtual environment.

Run ``nox`` for lint, types and the quick tests, ``nox -s tests`` for the whole suite (what
``make test`` runs).
"""

import nox

nox.needs_version = ">=2025.2.9"  # nox.project.dependency_groups
nox.options.default_venv_backend = "venv"

PYPROJECT = nox.project.load_toml("pyproject.toml")
DEV = nox.project.dependency_groups(PYPROJECT, "dev")


@nox.session(default=True)
def lint(session: nox.Session) -> None:
    """ruff check and mypy --strict."""
    session.install("-e", ".", *DEV)
    session.run("ruff", "check", "pipelines", "schemas", "tests", "benchmarks")
    session.run("mypy")


@nox.session(default=True)
def quick(session: nox.Session) -> None:
    """The fast part of the suite (no Prefect server, no browser, nothing slow)."""
    session.install("-e", ".[pointcloud]", *DEV)
    session.run("pytest", "-m", "not prefect and not browser and not slow", *session.posargs)


@nox.session(default=False)
def tests(session: nox.Session) -> None:
    """The whole suite."""
    session.install("-e", ".[pointcloud]", *DEV)
    session.run("pytest", *session.posargs)


if __name__ == "__main__":
    nox.main()
