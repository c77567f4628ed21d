#!/usr/bin/env python3
# /// script
# dependencies = ["nox>=2025.2.9"]
# ///
"""Task runner (nox): the checks of .ci/run, each session in a fresh virtual environment.

Run ``nox`` for lint, types and the quick tests, ``nox -s tests`` for the whole suite (what
``make test`` runs), ``nox -s minimum`` for the quick tests on the lowest versions pyproject.toml
allows (every ``>=`` lower bound pinned), which keeps those bounds honest. The sessions but
``minimum`` install with constraints.txt (the versions of a tested environment, ``make
constraints``), like scripts/bootstrap.sh.
"""

import nox

nox.needs_version = ">=2025.2.9"  # nox.project.dependency_groups
nox.options.default_venv_backend = "venv"

PYPROJECT = nox.project.load_toml("pyproject.toml")
DEV = nox.project.dependency_groups(PYPROJECT, "dev")
CONSTRAINTS = ("-c", "constraints.txt")


def lower_bounds(requirements: list[str]) -> list[str]:
    """``name==X`` for every requirement with a ``>=X`` lower bound (markers and extras dropped):
    the oldest versions pyproject.toml claims to work with."""
    import re

    pins = []
    for requirement in requirements:
        name = re.split(r"[<>=!~ ;\[]", requirement, maxsplit=1)[0]
        bound = re.search(r">=\s*([0-9][^,; ]*)", requirement)
        if bound:
            pins.append(f"{name}=={bound.group(1)}")
    return pins


@nox.session(default=False)
def minimum(session: nox.Session) -> None:
    """The quick tests on the lower bounds of the runtime dependencies (pyproject.toml)."""
    pins = lower_bounds(PYPROJECT["project"]["dependencies"])
    path = session.create_tmp() + "/minimum-constraints.txt"
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("\n".join(pins) + "\n")
    session.install("-c", path, "-e", ".", *DEV)
    session.run("pytest", "-m", "not prefect and not browser and not slow", *session.posargs)


@nox.session(default=True)
def lint(session: nox.Session) -> None:
    """ruff check and mypy --strict."""
    session.install(*CONSTRAINTS, "-e", ".", *DEV)
    session.run("ruff", "check", "pipelines", "schemas", "tests", "benchmarks")
    session.run("mypy")


@nox.session(default=True)
def quick(session: nox.Session) -> None:
    """The fast part of the suite (no Prefect server, no browser, nothing slow)."""
    session.install(*CONSTRAINTS, "-e", ".[pointcloud]", *DEV)
    session.run("pytest", "-m", "not prefect and not browser and not slow", *session.posargs)


@nox.session(default=False)
def tests(session: nox.Session) -> None:
    """The whole suite."""
    session.install(*CONSTRAINTS, "-e", ".[pointcloud]", *DEV)
    session.run("pytest", *session.posargs)


if __name__ == "__main__":
    nox.main()
