"""Packaging conventions (issue 12, sp-repo-review): licence, type markers, changelog, dependency
group, strict test and type settings, and a CI that lints, type-checks and refuses zero tests."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_licence_file_matches_the_declared_licence() -> None:
    project = PYPROJECT["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License")
    assert 'THE SOFTWARE IS PROVIDED "AS IS"' in text


def test_both_packages_ship_a_py_typed_marker() -> None:
    package_data = PYPROJECT["tool"]["setuptools"]["package-data"]
    for package in ("pipelines", "schemas"):
        assert (ROOT / package / "py.typed").is_file()
        assert "py.typed" in package_data[package]


def test_changelog_has_an_unreleased_section_and_the_first_version() -> None:
    lines = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8").splitlines()
    headings = [line for line in lines if line.startswith("## ")]
    assert headings[0] == "## [Unreleased]"
    assert any(h.startswith(f"## [{PYPROJECT['project']['version']}]") for h in headings)


def test_dev_tools_are_a_dependency_group_that_bootstrap_installs() -> None:
    assert "dev" not in PYPROJECT["project"].get("optional-dependencies", {})
    dev = PYPROJECT["dependency-groups"]["dev"]
    names = {re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0] for d in dev}
    assert names >= {"pytest", "ruff", "mypy", "hypothesis", "pypdf"}
    bootstrap = (ROOT / "scripts" / "bootstrap.sh").read_text(encoding="utf-8")
    assert '-e ".[pointcloud,acquisition]" --group dev' in bootstrap
    assert '"pip>=25.1"' in bootstrap  # the first pip that installs dependency groups


def test_pytest_and_mypy_are_strict() -> None:
    pytest_options = PYPROJECT["tool"]["pytest"]["ini_options"]
    assert pytest_options["xfail_strict"] is True
    assert pytest_options["log_level"] == "INFO"
    assert {"--strict-markers", "--strict-config"} <= set(pytest_options["addopts"])
    mypy = PYPROJECT["tool"]["mypy"]
    assert mypy["strict"] is True
    assert set(mypy["enable_error_code"]) >= {
        "ignore-without-code",
        "redundant-expr",
        "truthy-bool",
    }


def test_ci_lints_type_checks_and_refuses_zero_tests() -> None:
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    ruff, mypy, tests = ci.index("ruff check"), ci.index("bin/mypy"), ci.index("make test")
    assert ruff < tests and mypy < tests
    assert "no test ran" in ci


def test_pre_commit_runs_the_same_checks() -> None:
    config = (ROOT / ".pre-commit-config.yaml").read_text(encoding="utf-8")
    for hook in ("id: ruff-check", "id: ruff-format", "id: mypy"):
        assert hook in config


def test_installs_are_reproducible_from_the_constraints_file() -> None:
    constraints = (ROOT / "constraints.txt").read_text(encoding="utf-8").splitlines()
    pins = dict(line.split("==", 1) for line in constraints if "==" in line)
    runtime = {
        re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0].lower()
        for d in PYPROJECT["project"]["dependencies"]
    }
    assert runtime <= {name.lower() for name in pins}, runtime - {n.lower() for n in pins}
    assert not any(line.lower().startswith("microdisp") for line in constraints)
    bootstrap = (ROOT / "scripts" / "bootstrap.sh").read_text(encoding="utf-8")
    assert "constraints=(-c constraints.txt)" in bootstrap
    assert '"${constraints[@]}" -e ".[pointcloud,acquisition]" --group dev' in bootstrap
    assert "constraints:" in (ROOT / "Makefile").read_text(encoding="utf-8")  # make constraints
    nox = (ROOT / "noxfile.py").read_text(encoding="utf-8")
    assert "def minimum(" in nox and "lower_bounds(" in nox


def test_the_sdist_carries_the_demo_the_tests_and_the_citation() -> None:
    manifest = (ROOT / "MANIFEST.in").read_text(encoding="utf-8").splitlines()
    assert {"graft data/demo", "graft tests", "graft docs"} <= set(manifest)
    citation = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert "3D Microdisplacement Monitoring of Large Aircraft Assembly" in citation
    assert "family-names: Jia" in citation and "cff-version: 1.2.0" in citation
    assert 'doi: "10.1016/j.eng.2021.02.023"' in citation  # Engineering 19 (2022) 105-116
    project = PYPROJECT["project"]
    assert any(c.startswith("Topic :: Scientific/Engineering") for c in project["classifiers"])
    assert {"Documentation", "Changelog"} <= set(project["urls"])
