"""microdisp: in situ calibration of proximity sensors and 3-D microdisplacement monitoring.

Implements Jia et al., "3D Microdisplacement Monitoring of Large Aircraft Assembly with Automated
In Situ Calibration", Engineering 2021, with the conventions pinned in method.md.

Units: lengths in mm in every API and file; errors and displacements reported in µm; angles in
degrees in files and reports, radians inside the math.
"""

__all__ = ["__version__"]


def __getattr__(name: str) -> str:
    # ``__version__`` is looked up on first use: importlib.metadata costs ~0.1 s of start-up, which
    # ``microdisp --help`` should not pay (PEP 562 module __getattr__).
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("microdisp")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
        value = "0+unknown"
    globals()["__version__"] = value
    return value
