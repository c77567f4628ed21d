"""Widths of texts in the report's type, for the PDF's fixed table layout.

The stylesheet sets DejaVu Sans, which matplotlib ships (mpl-data/fonts/ttf): its advance widths
give a text's unbroken width in em without laying anything out. Kerning makes the laid-out text
a little narrower (measured: never more than 0.02 em wider); :data:`SLACK_EM` covers the rest.
The stylesheet's substitutes for a host without DejaVu (Liberation Sans, Arial) are narrower.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

#: Room added to each column's widest unbreakable text [em]: only a narrower column than that
#: lets a text run over its cell.
SLACK_EM = 0.05
#: Advance of a character the font has no glyph for [em] (DejaVu's digits are 0.636).
FALLBACK_EM = 0.65


@cache
def _advances(bold: bool) -> dict[int, float]:
    """Advance width [em] of each code point of DejaVu Sans (Book or Bold)."""
    import matplotlib
    from fontTools.ttLib import TTFont

    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    font = TTFont(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / name, lazy=True)
    per_em = float(font["head"].unitsPerEm)
    metrics = font["hmtx"].metrics
    return {point: metrics[glyph][0] / per_em for point, glyph in font.getBestCmap().items()}


def text_em(text: str, bold: bool = False) -> float:
    """Unbroken width of ``text`` [em] in DejaVu Sans."""
    advances = _advances(bold)
    return sum(advances.get(ord(char), FALLBACK_EM) for char in text)


def longest_word_em(text: str, bold: bool = False) -> float:
    """Width [em] of the widest run of ``text`` between spaces: where a line may not break."""
    return max((text_em(word, bold) for word in text.split()), default=0.0)
