"""CPCS → WCS registration from datum holes measured by a laser tracker (method.md §5).

numpy only: never imports polars or prefect, never touches files.
"""

from pipelines.registration.station import (
    Registration,
    register_station,
    registration_of,
    to_wcs,
)

__all__ = ["Registration", "register_station", "registration_of", "to_wcs"]
