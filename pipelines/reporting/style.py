"""How figures tell methods apart: colour AND marker AND line style AND hatch.

A report printed in greyscale must still separate weighted from unweighted, so every method has a
distinct marker, line style and hatch as well as a colour; the two colours (Okabe–Ito blue and
orange) also differ in luminance. Methods beyond the two named ones cycle through further styles.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

FONT_FAMILY: Final[str] = "DejaVu Sans"

RC_PARAMS: Final[dict[str, Any]] = {
    "font.family": FONT_FAMILY,
    "font.size": 7.5,
    "axes.titlesize": 8.0,
    "axes.labelsize": 7.5,
    "legend.fontsize": 7.0,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "axes.grid": True,
    "grid.color": "#d0d0d0",
    "grid.linewidth": 0.4,
    "axes.linewidth": 0.6,
    "lines.linewidth": 0.9,
    "hatch.linewidth": 0.5,
    "svg.fonttype": "none",  # real <text>: far fewer SVG nodes than glyph paths, selectable
    "svg.image_inline": True,
    "text.usetex": False,
}


@dataclass(frozen=True)
class MethodStyle:
    """The visual identity of one calibration method.

    Attributes
    ----------
    color : str
        Line / marker colour.
    marker : str
        Matplotlib marker.
    linestyle : str
        Matplotlib line style.
    hatch : str
        Matplotlib hatch for filled areas (boxes, bars).
    facecolor : str
        Fill of boxes.
    """

    color: str
    marker: str
    linestyle: str
    hatch: str
    facecolor: str


METHOD_STYLES: Final[dict[str, MethodStyle]] = {
    "weighted": MethodStyle("#0072B2", "o", "-", "////", "#cfe3f1"),
    "unweighted": MethodStyle("#E69F00", "^", "--", "\\\\\\\\", "#fbe7bf"),
}
_EXTRA_STYLES: Final[tuple[MethodStyle, ...]] = (
    MethodStyle("#009E73", "s", "-.", "xxxx", "#c8ece0"),
    MethodStyle("#CC79A7", "D", ":", "....", "#f2dcea"),
    MethodStyle("#555555", "v", "-", "++++", "#e0e0e0"),
)

SERIES_LINESTYLES: Final[tuple[str, ...]] = ("-", "--", "-.", ":")
SERIES_COLORS: Final[tuple[str, ...]] = ("#000000", "#0072B2", "#D55E00", "#009E73")


def method_style(method: str, methods: list[str] | tuple[str, ...] = ()) -> MethodStyle:
    """Style of a method; unknown methods take the next free extra style in ``methods`` order.

    Parameters
    ----------
    method : str
        Method name from the results files.
    methods : sequence of str
        Every method shown in the figure, to keep extra styles distinct.

    Returns
    -------
    MethodStyle
        The style.
    """
    if method in METHOD_STYLES:
        return METHOD_STYLES[method]
    extras = [m for m in methods if m not in METHOD_STYLES]
    index = extras.index(method) if method in extras else 0
    return _EXTRA_STYLES[index % len(_EXTRA_STYLES)]


def mpl_text(text: str) -> str:
    """Make free text safe for matplotlib: ``$`` would start mathtext.

    Parameters
    ----------
    text : str
        A label taken from the input files.

    Returns
    -------
    str
        The label with ``$`` escaped.
    """
    return text.replace("$", r"\$")
