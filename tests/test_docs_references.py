"""Nothing the product prints or renders points at a file the user does not have.

The user documentation is docs/dataset.md, docs/method.md and docs/operations.md (in the
repository and the source distribution). Code, --help texts and the report cite them, and cite
method.md by section (``method.md §4``): every cited file and section must exist.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from pipelines.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PRODUCT = [ROOT / "pipelines", ROOT / "schemas"]
SUFFIXES = {".py", ".html", ".j2", ".css", ".txt", ".md"}
#: Files that existed only beside the project while it was built, never shipped with it.
FOREIGN = re.compile(r"DATASET\.md|METHOD\.md|ARCHITECTURE\.md|\.\./shared|shared/research")
CITED_DOC = re.compile(r"\b([a-z_]+\.md)\b")
CITED_SECTION = re.compile(r"method\.md §\s?(\d+)(?:[–-](\d+))?")


def _product_files() -> list[Path]:
    return [p for root in PRODUCT for p in root.rglob("*") if p.is_file() and p.suffix in SUFFIXES]


def _help_texts() -> str:
    parser = build_parser()
    texts = [parser.format_help()]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            texts += [sub.format_help() for sub in action.choices.values()]
    assert len(texts) > 4, "the commands' help texts were not found"
    return "\n".join(texts)


def test_no_product_file_cites_a_file_outside_the_repository() -> None:
    offenders = [
        f"{p.relative_to(ROOT)}:{n}: {line.strip()}"
        for p in _product_files()
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if FOREIGN.search(line)
    ]
    offenders += [f"--help: {line}" for line in _help_texts().splitlines() if FOREIGN.search(line)]
    assert not offenders, "cite docs/dataset.md or docs/method.md instead:\n" + "\n".join(offenders)


#: Documents a helper is writing while its code has already landed (remove once they exist).
PENDING: set[str] = set()


def test_every_cited_document_exists() -> None:
    shipped = {p.name for p in DOCS.glob("*.md")} | {"README.md", "CHANGELOG.md"} | PENDING
    missing = sorted(
        f"{p.relative_to(ROOT)}: {name}"
        for p in _product_files()
        for name in set(CITED_DOC.findall(p.read_text(encoding="utf-8")))
        if name not in shipped
    )
    assert not missing, "cited documents that do not exist:\n" + "\n".join(missing)


def test_every_cited_section_of_method_md_exists() -> None:
    headings = set(re.findall(r"^## §(\d+) ", (DOCS / "method.md").read_text(), re.MULTILINE))
    assert headings >= {str(n) for n in range(1, 9)}  # sections are cited by number: keep them
    sources = [*_product_files(), *DOCS.glob("*.md"), ROOT / "README.md"]
    bad = sorted(
        f"{p.relative_to(ROOT)}: §{number}"
        for p in sources
        for first, last in CITED_SECTION.findall(p.read_text(encoding="utf-8"))
        for number in {first, last or first}
        if number not in headings
    )
    assert not bad, "method.md has no such section:\n" + "\n".join(bad)


@pytest.mark.parametrize("name", ["dataset.md", "method.md", "operations.md"])
def test_user_documents_ship_in_the_source_distribution(name: str) -> None:
    manifest = (ROOT / "MANIFEST.in").read_text(encoding="utf-8").split()
    assert (DOCS / name).is_file()
    assert "docs" in manifest, "MANIFEST.in must graft docs/ into the sdist"


#: An in-house issue number ("issue 9", "Issues 8"): a reader has no tracker to resolve it.
ISSUE = re.compile(r"\b[Ii]ssues? #?\d+")


def _issue_references() -> list[str]:
    sources = [*_product_files(), *DOCS.glob("*.md"), ROOT / "README.md"]
    return [
        f"{p.relative_to(ROOT).as_posix()}:{n}: {line.strip()}"
        for p in sources
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if ISSUE.search(line)
    ]


def test_issue_pattern() -> None:
    assert ISSUE.search("the pose design (issue 9)")
    assert ISSUE.search("Issue 12: ids") and ISSUE.search("see issue #10")
    assert not ISSUE.search("no issue here, 9 sensors") and not ISSUE.search("tissue 3")


def test_no_issue_numbers_in_code_or_documents() -> None:
    offenders = _issue_references()
    assert not offenders, "say what the thing is, not its issue number:\n" + "\n".join(offenders)


#: Loose modules moving into pipelines/run/ (README's layout names their new home instead).
MOVED_MODULES = {"run", "pipeline", "pipeline_uncertainty", "tables", "pose_design", "validate"}


def test_readme_layout_names_every_package() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    layout = readme.split("## Layout", 1)[1].split("\n## ", 1)[0]
    listed = set(re.findall(r"^(pipelines/[\w./]+|schemas/)", layout, re.MULTILINE))
    pipelines = ROOT / "pipelines"
    present = {f"pipelines/{p.name}/" for p in pipelines.iterdir() if (p / "__init__.py").is_file()}
    present |= {
        f"pipelines/{p.name}"
        for p in pipelines.glob("*.py")
        if p.stem not in {"__init__", *MOVED_MODULES}
    }
    missing = sorted(present - listed)
    assert not missing, "README.md's ## Layout has no line for:\n" + "\n".join(missing)
