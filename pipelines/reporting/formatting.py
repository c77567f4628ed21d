"""The one place where report numbers become text.

Every number in the report goes through :func:`fmt` (bare number, for table cells whose header
carries the unit) or :func:`fmt_q` (number followed by its unit, for running text). The number of
decimals depends only on the kind of quantity, so the same value is always printed the same way:
accuracy figures in µm with 2 decimals, lengths in mm with 3 decimals (1 µm), direction components
with 5 decimals, angles in degrees with 4 decimals.

Negative numbers use the ASCII hyphen-minus so that text copied from the report (or extracted from
the PDF) compares equal to the values in the results files.
"""

from __future__ import annotations

import math
from typing import Final, Literal

Kind = Literal["um", "mm", "unit", "deg", "count", "s", "min", "h", "m", "ratio"]

DECIMALS: Final[dict[Kind, int]] = {
    "um": 2,  # errors, residuals, displacements [µm]
    "mm": 3,  # positions [mm]: 1 µm resolution
    "unit": 5,  # direction-vector components [-]
    "deg": 4,  # angles [°]
    "count": 0,
    "s": 1,
    "min": 1,
    "h": 2,
    "m": 1,
    "ratio": 3,  # histogram weights λ [-]
}

UNIT_SYMBOL: Final[dict[Kind, str]] = {
    "um": "µm",
    "mm": "mm",
    "unit": "",
    "deg": "°",
    "count": "",
    "s": "s",
    "min": "min",
    "h": "h",
    "m": "m",
    "ratio": "",
}

MISSING: Final[str] = "—"


def fmt(value: float | int | None, kind: Kind) -> str:
    """Format a number with the fixed number of decimals of its kind, without unit.

    Parameters
    ----------
    value : float, int or None
        The number; ``None`` and NaN print as an em dash.
    kind : str
        The kind of quantity, a key of :data:`DECIMALS`.

    Returns
    -------
    str
        E.g. ``fmt(-9.8, "um") == "-9.80"``; ``-0.00`` is printed as ``0.00``.
    """
    if value is None:
        return MISSING
    number = float(value)
    if math.isnan(number):
        return MISSING
    if math.isinf(number):
        return "∞" if number > 0 else "-∞"
    text = f"{number:.{DECIMALS[kind]}f}"
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]
    return text


def fmt_q(value: float | int | None, kind: Kind) -> str:
    """Format a number followed by its unit symbol, e.g. ``"14.12 µm"`` or ``"0.0373°"``.

    Parameters
    ----------
    value : float, int or None
        The number; ``None`` and NaN print as an em dash without unit.
    kind : str
        The kind of quantity, a key of :data:`DECIMALS`.

    Returns
    -------
    str
        The formatted quantity.
    """
    text = fmt(value, kind)
    symbol = UNIT_SYMBOL[kind]
    if text == MISSING or not symbol:
        return text
    if symbol == "°":
        return f"{text}°"
    return f"{text} {symbol}"


def fmt_vector(values: tuple[float, ...] | list[float], kind: Kind) -> str:
    """Format a vector as ``[a b c]`` (the paper's Table 2 style), without unit.

    Parameters
    ----------
    values : sequence of float
        The components.
    kind : str
        The kind of quantity of every component.

    Returns
    -------
    str
        E.g. ``"[-0.10 2.30 -1.00]"``.
    """
    return "[" + " ".join(fmt(v, kind) for v in values) + "]"


def fmt_range(low: float | None, high: float | None, kind: Kind) -> str:
    """Format a closed range as ``low … high`` (the paper's "d (Dur.)" style), without unit.

    Parameters
    ----------
    low, high : float or None
        The bounds.
    kind : str
        The kind of quantity of both bounds.

    Returns
    -------
    str
        E.g. ``"-57.70 … 56.20"``.
    """
    return f"{fmt(low, kind)} … {fmt(high, kind)}"
