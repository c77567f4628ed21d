"""``microdisp nightly`` and ``microdisp schedule``.

Their parsers and handlers live in :mod:`pipelines.nightly.cli` for now (helper ``faults`` moves
them here); this module only registers them.
"""

from __future__ import annotations

from typing import Any


def register(sub: Any) -> None:
    """Add the ``nightly`` and ``schedule`` sub-parsers."""
    from pipelines.nightly.cli import add_commands

    add_commands(sub)
