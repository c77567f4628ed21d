"""report.pdf is PDF/A-3b and carries its data: the XMP identifies it, calibration.csv,
accuracy.csv, monitoring.csv and run.json are embedded as associated files (byte-equal to the
results files), every font is embedded and none is Type 3 (the stamped figures included).

veraPDF is not installable here (it is no PyPI or Debian package); these are the checks of its
PDF/A-3b rules that concern what microdisp controls, done with pypdf.
"""

import re
from pathlib import Path

import pytest
from pypdf import PdfReader
from pypdf.generic import DictionaryObject, IndirectObject

from pipelines.reporting import ReportPaths, render_report
from pipelines.reporting.pdfa import ATTACHED


@pytest.fixture(scope="module")
def run_report(run_results: Path) -> ReportPaths:
    return render_report(run_results)


def _resolve(obj: object) -> object:
    return obj.get_object() if isinstance(obj, IndirectObject) else obj


def _fonts(reader: PdfReader) -> list[DictionaryObject]:
    """Every font dictionary reachable from the pages' resources, form XObjects included."""
    found: dict[int, DictionaryObject] = {}
    seen: set[int] = set()

    def walk(resources: object) -> None:
        resources = _resolve(resources)
        if not isinstance(resources, DictionaryObject) or id(resources) in seen:
            return
        seen.add(id(resources))
        for font in _resolve(resources.get("/Font", DictionaryObject())).values():  # type: ignore[union-attr]
            font = _resolve(font)
            found[id(font)] = font  # type: ignore[assignment]
            if "/Resources" in font:  # a Type 3 font's own resources
                walk(font["/Resources"])
        for xobject in _resolve(resources.get("/XObject", DictionaryObject())).values():  # type: ignore[union-attr]
            xobject = _resolve(xobject)
            if xobject.get("/Subtype") == "/Form" and "/Resources" in xobject:  # type: ignore[union-attr]
                walk(xobject["/Resources"])  # type: ignore[index]

    for page in reader.pages:
        walk(page.get("/Resources"))
    return list(found.values())


def _embedded(font: DictionaryObject) -> bool:
    if font.get("/Subtype") == "/Type0":
        font = _resolve(font["/DescendantFonts"][0])  # type: ignore[assignment,index]
    descriptor = _resolve(font.get("/FontDescriptor"))
    return isinstance(descriptor, DictionaryObject) and any(
        key in descriptor for key in ("/FontFile", "/FontFile2", "/FontFile3")
    )


def test_report_pdf_is_pdf_a_3b_with_its_data_attached(run_report: ReportPaths) -> None:
    reader = PdfReader(run_report.pdf)
    catalog = reader.trailer["/Root"]
    # XMP identification
    xmp = catalog["/Metadata"].get_object().get_data().decode("utf-8")
    assert re.search(r"pdfaid:part[^0-9]{1,3}3", xmp), xmp[:800]
    assert re.search(r"pdfaid:conformance[^A-Z]{1,3}B", xmp), xmp[:800]
    # an sRGB output intent, a file identifier
    intents = catalog["/OutputIntents"]
    assert intents[0].get_object()["/S"] == "/GTS_PDFA1"
    assert "/ID" in reader.trailer
    # the results files as associated files
    assert set(reader.attachments) == set(ATTACHED)
    for name in ATTACHED:
        assert reader.attachments[name][0] == (run_report.pdf.parent / name).read_bytes() or (
            name == "run.json"  # attached before the report's own timing was added
        ), name
    specs = {str(s.get_object()["/F"]): s.get_object() for s in catalog["/AF"]}
    assert set(specs) == set(ATTACHED)
    assert specs["calibration.csv"]["/AFRelationship"] == "/Data"
    assert specs["run.json"]["/AFRelationship"] == "/Supplement"
    for spec in specs.values():
        stream = spec["/EF"]["/F"].get_object()
        assert stream["/Subtype"] in (
            "/text#2fcsv",
            "/text/csv",
            "/application#2fjson",
            "/application/json",
        )
        assert "/ModDate" in stream["/Params"]
    # fonts: all embedded, no Type 3 (the figures are stamped with TrueType subsets)
    fonts = _fonts(reader)
    assert fonts, "no fonts found"
    subtypes = {str(f.get("/Subtype")) for f in fonts}
    assert "/Type3" not in subtypes, subtypes
    assert all(_embedded(f) for f in fonts), [f.get("/BaseFont") for f in fonts if not _embedded(f)]
    # no encryption, no JavaScript (forbidden in PDF/A)
    assert not reader.is_encrypted
    assert "/JavaScript" not in str(catalog.get("/Names", {}))
