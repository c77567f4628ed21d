"""Every equation the code cites is defined in docs/method.md, under the paper's number.

Code cites the paper's equations beside the lines that implement them (``Eq. 15``,
``Eqs. 18–22``, ``Eq. (9)``); a reader must find each one in method.md. The convention there: an
equation is *defined* on an indented formula line that ends with its number in parentheses,
``(Eq. 9)`` or ``(Eq. 13 with a pivot)`` (a remark may follow the number), and nowhere else;
headings and prose only cite. A range ``Eqs. 16–22`` cites every equation in it.

Sources: every text file of pipelines/ and schemas/ (code, templates), and the other documents
(docs/*.md but method.md itself, README.md, CONTRIBUTING.md). method.md's own headings cite
the paper's ranges (``Eqs. 1–4``), which include steps of the paper's derivation it paraphrases.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
METHOD = ROOT / "docs" / "method.md"
PRODUCT = [ROOT / "pipelines", ROOT / "schemas"]
SUFFIXES = {".py", ".html", ".j2", ".css", ".txt", ".md"}

#: ``Eq. 4``, ``Eq. (9)``, ``Eq 9``; ``Eqs.`` takes a list: ``Eqs. 13–22``, ``Eqs. 5–7, 13``,
#: ``Eqs. (9) and (12)``. A singular ``Eq.`` takes one number (``K of Eq. 18, 1 to 10000``).
CITED = re.compile(
    r"\bEq\.?\s?\(?(?P<one>\d+)\)?"
    r"|\bEqs\.?\s?(?P<list>\(?\d+\)?(?:\s?(?:[–-]|,|and|&)\s?\(?\d+\)?)*)"
)
#: An indented formula line ending in ``(Eq. N)`` or ``(Eq. N<space or comma>remark)``.
DEFINED = re.compile(r"^ {4,}\S.*\(Eq\. (\d+)(?:[ ,][^()]*)?\)\s*$", re.MULTILINE)


def cited_numbers(text: str) -> set[int]:
    """The equation numbers ``text`` cites, ranges expanded."""
    numbers: set[int] = set()
    for match in CITED.finditer(text):
        if match["one"]:
            numbers.add(int(match["one"]))
            continue
        for part in re.split(r",|\band\b|&", match["list"]):
            bounds = [int(n) for n in re.findall(r"\d+", part)]
            numbers.update(range(bounds[0], bounds[-1] + 1))
    return numbers


def defined_numbers(text: str) -> list[int]:
    """The equation numbers ``text`` defines, once per definition line."""
    return [int(n) for n in DEFINED.findall(text)]


def _sources() -> list[Path]:
    product = [p for root in PRODUCT for p in root.rglob("*") if p.suffix in SUFFIXES]
    documents = [p for p in (ROOT / "docs").glob("*.md") if p != METHOD]
    documents += [p for p in (ROOT / "README.md", ROOT / "CONTRIBUTING.md") if p.is_file()]
    return sorted(p for p in product + documents if p.is_file())


def _citations() -> dict[int, list[str]]:
    where: dict[int, list[str]] = {}
    for path in _sources():
        lines = path.read_text(encoding="utf-8").splitlines()
        for n, line in enumerate(lines, 1):
            for number in cited_numbers(line):
                where.setdefault(number, []).append(f"{path.relative_to(ROOT)}:{n}")
    return where


def test_the_citation_parser() -> None:
    assert cited_numbers("the forward model (Eq. 4 into Eq. 9)") == {4, 9}
    assert cited_numbers("Eqs. 13–22: constraints") == set(range(13, 23))
    assert cited_numbers("Combining Eqs. (9) and (12), and Eq. (13)") == {9, 12, 13}
    assert cited_numbers("§2 (Eqs. 5–7, 13)") == {5, 6, 7, 13}
    assert cited_numbers("K of Eq. 18, 1 to 10000 (default 20)") == {18}
    assert cited_numbers("the plane (Eq 9)") == {9}
    assert cited_numbers("Equation-free text, eqs lower case, Eq.") == set()


def test_the_definition_parser() -> None:
    text = (
        "## §2 The plane (Eqs. 5–13)\n"
        "prose citing Eq. 9 defines nothing\n"
        "    n_i · p + d_i = 0                 (Eq. 9)\n"
        "    d_i = d_0 − n_i · T               (Eq. 13 with a pivot)\n"
        "    λ_i = c_k / max(c)                (Eq. 18, 0 < λ_i ≤ 1)\n"
        "    see (Eq. 4) in the middle of a formula line, then more\n"
    )
    assert defined_numbers(text) == [9, 13, 18]


def test_the_code_cites_equations() -> None:
    # not vacuous: the code's best-known citations are found
    assert set(_citations()) >= {4, 6, 9, 13, 15, 18, 19, 21, 22}


def test_every_cited_equation_is_defined_in_method_md() -> None:
    defined = set(defined_numbers(METHOD.read_text(encoding="utf-8")))
    missing = {n: where for n, where in sorted(_citations().items()) if n not in defined}
    assert not missing, "docs/method.md defines no such equation (add a '(Eq. N)' line):\n" + (
        "\n".join(f"Eq. {n}: cited at {', '.join(where[:5])}" for n, where in missing.items())
    )


def test_no_equation_is_defined_twice() -> None:
    numbers = defined_numbers(METHOD.read_text(encoding="utf-8"))
    twice = sorted({n for n in numbers if numbers.count(n) > 1})
    assert twice == [], f"docs/method.md defines Eq. {twice} more than once"


#: What the paper's equation says, in method.md's notation: a renumbering fails here.
PAPER = {
    4: "P = O + δ t",
    6: "R = Rx(α) · Ry(β) · Rz(γ)",
    7: "T = (l, m, n)",
    9: "n_i · p + d_i = 0",
    13: "n_i = R n_0",
    14: "P_i = O + δ_i t",
    15: "f_i(O, t) = n_i · (O + δ_i t) + d_i = 0",
    18: "λ_i = c_k / max_k(c_k)",
    19: "g_i(O, t) = max(|f_i(O, t)| − λ_i ε, 0)",
    21: "G(O, t) = ½ Σ_i g_i(O, t)²",
    22: "argmin",
}


@pytest.mark.parametrize("number", sorted(PAPER))
def test_the_definition_is_the_papers_equation(number: int) -> None:
    lines = [
        line
        for line in METHOD.read_text(encoding="utf-8").splitlines()
        if defined_numbers(line + "\n") == [number]
    ]
    assert len(lines) == 1, f"Eq. {number}: {len(lines)} definition lines"
    assert PAPER[number] in lines[0], f"Eq. {number} is defined as {lines[0].strip()!r}"
