"""The exceptions microdisp raises on purpose. Each message says what is missing or wrong."""


class MicrodispError(Exception):
    """Base of every deliberate microdisp error."""


class DegenerateGeometryError(MicrodispError, ValueError):
    """Points or poses cannot determine the requested geometry (too few, collinear, ...)."""


class ObservabilityError(DegenerateGeometryError):
    """The calibration poses cannot determine the five degrees of freedom of (O, t)."""


class CalibrationError(MicrodispError, RuntimeError):
    """The optimiser failed or the data cannot support a calibration."""


class InputError(MicrodispError, ValueError):
    """An input file is unreadable or structurally wrong.

    The message names the file and, where known, the column and the line (1-based, header = 1).
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        column: str | None = None,
        line: int | None = None,
    ) -> None:
        self.file = file
        self.column = column
        self.line = line
        where = ", ".join(
            part
            for part in (
                f"file {file}" if file else "",
                f"column '{column}'" if column else "",
                f"line {line}" if line is not None else "",
            )
            if part
        )
        super().__init__(f"{where}: {message}" if where else message)
