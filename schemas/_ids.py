"""The identifier pattern and text limits of dataset.md, without dataframely.

Modules that only check an identifier or a text length (the manifest reader, the stream reader)
import these from here, so that importing them does not import dataframely (whose sqlalchemy import
is a large part of a command's start-up); :mod:`schemas._spec` re-exports them.
"""

#: The sensor_id (and hole_id, pose_id) pattern of dataset.md: ASCII letters, digits, ``. _ -``,
#: not starting with ``-`` (a cell a spreadsheet would read as a formula).
ID_PATTERN = r"^[A-Za-z0-9._][A-Za-z0-9._-]*$"
#: The same pattern, as written in messages.
ID_PATTERN_TEXT = "[A-Za-z0-9._-]+ not starting with '-'"
#: Longest free text in a table cell (positioner, stage name) [characters].
MAX_TEXT_LENGTH = 10_000
