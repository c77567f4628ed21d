"""report.pdf as PDF/A-3b with its data: the archived report carries the numbers it shows.

WeasyPrint writes the PDF/A-3b variant (:data:`PDF_VARIANT`): an sRGB output intent, XMP
metadata identifying the file (``pdfaid:part`` 3, ``pdfaid:conformance`` B), a file identifier,
and the results files of :data:`ATTACHED` embedded as associated files (the catalogue's ``/AF``,
each file specification with its ``/AFRelationship``: ``Data`` for the tables, ``Supplement``
for run.json, and a MIME type and dates on each embedded file). The figures stamped on later
(:mod:`pipelines.reporting.overlay`) are drawn by matplotlib with embedded TrueType fonts
(``pdf.fonttype`` 42, :func:`pipelines.reporting.drawing.to_pdf`), so every font of the file is
embedded and none is Type 3.

run.json is attached as written before the report was drawn: the run.json beside the PDF adds
the report's own timing (``timings_s``), nothing else.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

PDF_VARIANT = "pdf/a-3b"
#: Results files attached to report.pdf, and their relationship to it (ISO 32000-2, 7.11.3).
ATTACHED = {
    "calibration.csv": ("Data", "calibrated O and t of every sensor, repeat, method and frame"),
    "accuracy.csv": ("Data", "box statistics of the projection errors per sensor and method"),
    "monitoring.csv": ("Data", "displacements during and after each assembly stage"),
    "run.json": ("Supplement", "what was run, on what, with which settings; each sensor's status"),
}


def pdf_options(results_dir: Path) -> dict[str, Any]:
    """Keyword arguments of WeasyPrint's ``Document.write_pdf`` for report.pdf: the PDF/A-3b
    variant and the results files of :data:`ATTACHED` that exist in ``results_dir``."""
    from weasyprint import Attachment

    attachments = []
    for name, (relationship, description) in ATTACHED.items():
        path = Path(results_dir) / name
        if not path.is_file():
            continue
        modified = datetime.fromtimestamp(path.stat().st_mtime, UTC)
        common = {
            "string": path.read_bytes(),
            "name": name,
            "description": description,
            "created": modified,
            "modified": modified,
        }
        try:
            attachments.append(Attachment(**common, relationship=relationship))
        except TypeError:  # a WeasyPrint without attachment relationships (before 63)
            attachments.append(Attachment(**common))
    return {"pdf_variant": PDF_VARIANT, "attachments": attachments}
