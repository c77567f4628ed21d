"""microdisp: in situ calibration of proximity sensors and 3-D microdisplacement monitoring.

Implements Jia et al., "3D Microdisplacement Monitoring of Large Aircraft Assembly with Automated
In Situ Calibration", Engineering 2021, with the conventions pinned in METHOD.md.

Units: lengths in mm in every API and file; errors and displacements reported in µm; angles in
degrees in files and reports, radians inside the math.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("microdisp")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0+unknown"

__all__ = ["__version__"]
