"""The one dataset-id rule, applied wherever a dataset id is parsed (manifest, nightly inbox).

A dataset id names a results folder ``<out>/<id>``; while a run writes, the folder is the hidden
``<out>/.<id>.tmp-<12 hex>`` (and an earlier result is set aside as ``.<id>.old-<12 hex>``). So
an id must be one path component that every filesystem accepts, with room for that suffix:

- only ``A-Z a-z 0-9 . _ -`` (no path separator, NUL, control character, space, non-ASCII);
- not ``.`` or ``..``, and no leading or trailing dot;
- at most :data:`MAX_DATASET_ID_LENGTH` characters: NAME_MAX (255 bytes) minus the
  temporary-folder decoration (:data:`TEMPORARY_DECORATION` characters).
"""

import re

from pipelines.errors import InputError

#: Longest file name (one path component) on Linux, macOS and Windows filesystems [bytes].
NAME_MAX = 255
#: ``"." + id + ".tmp-" + 12 hex digits``: what the temporary results folder adds to the id.
TEMPORARY_DECORATION = len(".") + len(".tmp-") + 12
#: The longest dataset id that still names its temporary folder.
MAX_DATASET_ID_LENGTH = NAME_MAX - TEMPORARY_DECORATION
#: The rule in words, as messages quote it.
DATASET_ID_RULE = (
    f"1–{MAX_DATASET_ID_LENGTH} characters of A-Z a-z 0-9 . _ -, not starting or ending with a dot"
)
_ALLOWED = re.compile(r"[A-Za-z0-9._-]+")


def dataset_id_problem(value: object) -> str | None:
    """Why ``value`` cannot be a dataset id, or None when it can (module docstring)."""
    if not isinstance(value, str):
        return f"must be text, got {type(value).__name__}"
    if not value:
        return "is empty"
    if len(value) > MAX_DATASET_ID_LENGTH:
        return (
            f"is {len(value)} characters long: at most {MAX_DATASET_ID_LENGTH} fit a folder "
            f"name with the temporary suffix ({NAME_MAX} − {TEMPORARY_DECORATION})"
        )
    if value in {".", ".."}:
        return "names the folder itself or its parent"
    bad = sorted({c for c in value if not _ALLOWED.fullmatch(c)})
    if bad:
        shown = ", ".join(repr(c) for c in bad[:5])
        return f"has characters outside A-Z a-z 0-9 . _ - ({shown})"
    if value.startswith(".") or value.endswith("."):
        return "starts or ends with a dot"
    return None


def check_dataset_id(value: object, *, file: str | None = None) -> str:
    """Return ``value`` when it is a valid dataset id; raise :class:`InputError` otherwise.

    The message is ``[dataset] id <why> (rule: …), got <repr>``.
    """
    problem = dataset_id_problem(value)
    if problem is None and isinstance(value, str):
        return value
    shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:77] + "..."
    raise InputError(f"[dataset] id {problem} (rule: {DATASET_ID_RULE}), got {shown}", file=file)
