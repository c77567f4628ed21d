"""A GCS 2.0 twin controller: a C-887-like hexapod controller on loopback TCP, backed by the twin.

Speaks the subset microdisp uses, in PI's GCS 2.0 syntax as PIPython sends and parses it
(pipython/pidevice/gcsmessages.py and gcscommands.py, read for this module):

- a command is one line ``MNEMONIC [item value]…`` ending in LF; single-character commands
  (``#5`` = chr(5) moving?, ``#7`` = chr(7) ready?, ``#24`` = chr(24) stop all) come without LF;
- an answer line ends in LF; a multi-line answer ends every line but the last in SPACE LF;
- axis answers are ``X=1.000000 \\n…W=0.000000\\n``; ``VMO?`` answers ``1`` or ``0``;
- a command never answers (a failed query answers an empty line); an error (unknown command,
  a target out of limits, …) is stored and ``ERR?`` returns it and clears it (0 when none).
  PIPython sends ``ERR?`` after every command and query (``errcheck``), so a stored error
  raises ``GCSError`` at the call that caused it;
- on connect, PIPython's GCSDevice asks ``CSV?`` (GCS version: 2.0 here), ``*IDN?`` (device
  name) and ``HLP?`` (the supported commands, for its ``Has…`` checks); ``SAI?`` lists the axes.

Commands: ``*IDN?``, ``CSV?``, ``HLP?``, ``SAI?``, ``SAI? ALL``, ``MOV``, ``MOV?``, ``POS?``,
``ONT?``, ``VMO?``, ``SPI``, ``SPI?``, ``SVO?``, ``FRF?``, ``ERR?``, ``HLT``, ``STP``, ``#24``,
``#5``, ``#7``, ``VLS``, ``VLS?``, ``DIO``, ``DIO?``, ``TAV?`` (the twin sensors' readings [mm]
as analog inputs 1…n, in sensors.csv order: the twin DAQ reads them).

The workspace is the declared box (``travel_mm`` ± about 0, ``tilt_deg`` ±) and, when given, a
:class:`~pipelines.planning.hexapod.HexapodGeometry`'s strut lengths (the coupled workspace).
A move takes ``move_time_s`` (``ONT?`` answers 0 until then); ``HLT``/``STP`` stop it where it is
and store error 10. ``SPI`` with a rotation not zero stores error 9 (pivot not settable).

Faults (:class:`Faults`): close the connection at the N-th ``MOV`` (dropped link), store an error
at the N-th ``MOV`` and refuse it (controller error). Every line received is logged
(:attr:`TwinController.log`), so a test can tell that ``HLT`` or ``STP`` was sent.
"""

from __future__ import annotations

import socket
import socketserver
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pipelines.acquisition.bench import AXES, TwinBench
from pipelines.planning.hexapod import HexapodGeometry, strut_margin_mm

PIVOT_AXES_RST = ("R", "S", "T")
PIVOT_AXES_XYZ = ("X", "Y", "Z")
ERR_PARAM_SYNTAX = 1
ERR_UNKNOWN_COMMAND = 2
ERR_POS_OUT_OF_LIMITS = 7
ERR_SET_PIVOT_NOT_POSSIBLE = 9
ERR_STOP = 10
ERR_INVALID_AXIS = 15
ERR_INVALID_ANALOG_INPUT = 14
IDN = "(c)2026 microdisp twin of Physik Instrumente (PI) GmbH & Co. KG, C-887.TWIN, 0, 2.0.0"
#: What HLP? lists (PIPython derives its Has… answers from the first word of each line).
HELP_COMMANDS = (
    "*IDN?",
    "CSV?",
    "HLP?",
    "SAI?",
    "MOV",
    "MOV?",
    "POS?",
    "ONT?",
    "VMO?",
    "SPI",
    "SPI?",
    "SVO?",
    "FRF?",
    "ERR?",
    "HLT",
    "STP",
    "VLS",
    "VLS?",
    "DIO",
    "DIO?",
    "TAV?",
)


@dataclass(frozen=True)
class Faults:
    """Faults on demand (module docstring); 0 = never. Moves are counted from 1 over the
    controller's life, across connections."""

    drop_at_move: int = 0
    error_at_move: int = 0
    error_code: int = 5  # PI_CNTR_MOVE_WITHOUT_REF_OR_NO_SERVO: what a tripped servo gives


@dataclass(frozen=True)
class Workspace:
    """Where the twin hexapod can go: the ± box per axis and, given a geometry, every strut
    within its range by inverse kinematics (planning/hexapod.py) about the current pivot."""

    travel_mm: tuple[float, float, float] = (17.0, 17.0, 6.5)
    tilt_deg: tuple[float, float, float] = (10.0, 10.0, 21.0)
    geometry: HexapodGeometry | None = None

    def contains(self, xyzuvw: NDArray[np.float64], pivot_mm: NDArray[np.float64]) -> bool:
        limits = np.array([*self.travel_mm, *self.tilt_deg])
        if np.any(np.abs(xyzuvw) > limits + 1e-12):
            return False
        if self.geometry is None:
            return True
        pose = np.concatenate([xyzuvw[3:], xyzuvw[:3]])[np.newaxis]
        return bool(strut_margin_mm(self.geometry, pose, pivot_mm)[0] >= 0.0)


@dataclass
class _State:
    """The controller's state, shared by its connections (guarded by ``lock``)."""

    bench: TwinBench
    workspace: Workspace
    faults: Faults
    pivot_axes: tuple[str, str, str]
    move_time_s: float
    error: int = 0
    moves: int = 0
    velocity: float = 1.0
    start: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    move_started: float = 0.0
    dio: dict[int, int] = field(default_factory=dict)
    dio_pulses: dict[int, int] = field(default_factory=dict)
    log: list[str] = field(default_factory=list)
    lock: threading.RLock = field(default_factory=threading.RLock)

    def position(self) -> NDArray[np.float64]:
        """Commanded pose along the way: linear from the start to the target over move_time_s."""
        if self.move_time_s <= 0.0:
            return self.bench.target.copy()
        share = min(1.0, (time.monotonic() - self.move_started) / self.move_time_s)
        position: NDArray[np.float64] = self.start + share * (self.bench.target - self.start)
        return position

    def on_target(self) -> bool:
        return self.move_time_s <= 0.0 or (time.monotonic() - self.move_started >= self.move_time_s)


class _Dropped(Exception):
    """The fault 'connection dropped': the handler closes the socket."""


def _number(value: float) -> str:
    return f"{value:.6f}"


def _answer(lines: list[str]) -> str:
    """A GCS answer: every line but the last ends in SPACE LF."""
    return " \n".join(lines) + "\n"


def _pairs(args: list[str]) -> list[tuple[str, float]] | None:
    if len(args) % 2 or not args:
        return None
    try:
        return [(args[i].upper(), float(args[i + 1])) for i in range(0, len(args), 2)]
    except ValueError:
        return None


class _Interpreter:
    """One GCS line → the answer text (or None); errors are stored in the state."""

    def __init__(self, state: _State) -> None:
        self.s = state
        self.handlers: dict[str, Callable[[list[str]], str | None]] = {
            "*IDN?": lambda a: IDN + "\n",
            "CSV?": lambda a: "2.0\n",
            "HLP?": self._help,
            "SAI?": lambda a: _answer(list(AXES)),
            "MOV": self._mov,
            "MOV?": lambda a: self._axes_answer(a, self.s.bench.target),
            "POS?": lambda a: self._axes_answer(a, self.s.position()),
            "ONT?": lambda a: self._flags(a, self.s.on_target()),
            "SVO?": lambda a: self._flags(a, True),
            "FRF?": lambda a: self._flags(a, True),
            "VMO?": self._vmo,
            "SPI": self._spi,
            "SPI?": self._qspi,
            "ERR?": self._err,
            "HLT": self._halt,
            "STP": self._halt,
            "VLS": self._vls,
            "VLS?": lambda a: f"{self.s.velocity:.6f}\n",
            "DIO": self._dio,
            "DIO?": self._qdio,
            "TAV?": self._tav,
        }

    def fail(self, code: int) -> None:
        if self.s.error == 0:  # GCS keeps the first error until ERR? reads it
            self.s.error = code

    def __call__(self, line: str) -> str | None:
        if line in ("\x05", "\x07", "\x18"):
            return self._single(line)
        words = line.split()
        if not words:
            return None
        name = words[0].upper()
        handler = self.handlers.get(name)
        if handler is None:
            self.fail(ERR_UNKNOWN_COMMAND)
            answer = None
        else:
            answer = handler(words[1:])
        if answer is None and name.endswith("?"):
            return "\n"  # a failed query answers an empty line; ERR? then says why
        return answer

    def _single(self, char: str) -> str | None:
        if char == "\x05":  # #5: bit mask of moving axes, hex
            return ("3F" if not self.s.on_target() else "0") + "\n"
        if char == "\x07":  # #7: controller ready = chr(177)
            return chr(177) + "\n"
        self._halt([])  # #24: stop all
        return None

    def _help(self, args: list[str]) -> str:
        return _answer(["The following commands are valid:", *HELP_COMMANDS, "end of help"])

    def _axes(self, args: list[str]) -> list[str] | None:
        axes = [a.upper() for a in args] or list(AXES)
        if any(a not in AXES for a in axes):
            self.fail(ERR_INVALID_AXIS)
            return None
        return axes

    def _axes_answer(self, args: list[str], values: NDArray[np.float64]) -> str | None:
        axes = self._axes(args)
        if axes is None:
            return None
        return _answer([f"{a}={_number(float(values[AXES.index(a)]))}" for a in axes])

    def _flags(self, args: list[str], flag: bool) -> str | None:
        axes = self._axes(args)
        if axes is None:
            return None
        return _answer([f"{a}={int(flag)}" for a in axes])

    def _target(self, args: list[str]) -> NDArray[np.float64] | None:
        pairs = _pairs(args)
        if pairs is None:
            self.fail(ERR_PARAM_SYNTAX)
            return None
        target = self.s.bench.target.copy()
        for axis, value in pairs:
            if axis not in AXES:
                self.fail(ERR_INVALID_AXIS)
                return None
            target[AXES.index(axis)] = value
        return target

    def _vmo(self, args: list[str]) -> str | None:
        target = self._target(args)
        if target is None:
            return None
        return f"{int(self.s.workspace.contains(target, self.s.bench.pivot_mm))}\n"

    def _mov(self, args: list[str]) -> None:
        target = self._target(args)
        if target is None:
            return
        self.s.moves += 1
        if self.s.faults.drop_at_move == self.s.moves:
            raise _Dropped
        if self.s.faults.error_at_move == self.s.moves:
            self.fail(self.s.faults.error_code)
            return
        if not self.s.workspace.contains(target, self.s.bench.pivot_mm):
            self.fail(ERR_POS_OUT_OF_LIMITS)
            return
        self.s.start = self.s.position()
        self.s.move_started = time.monotonic()
        self.s.bench.move(target)

    def _spi(self, args: list[str]) -> None:
        pairs = _pairs(args)
        if pairs is None or sorted(a for a, _ in pairs) != sorted(self.s.pivot_axes):
            self.fail(ERR_INVALID_AXIS if pairs is not None else ERR_PARAM_SYNTAX)
            return
        if np.any(self.s.bench.target[3:] != 0.0):
            self.fail(ERR_SET_PIVOT_NOT_POSSIBLE)
            return
        values = dict(pairs)
        self.s.bench.pivot_mm = np.array([values[a] for a in self.s.pivot_axes])

    def _qspi(self, args: list[str]) -> str | None:
        axes = [a.upper() for a in args] or list(self.s.pivot_axes)
        if any(a not in self.s.pivot_axes for a in axes):
            self.fail(ERR_INVALID_AXIS)
            return None
        pivot = self.s.bench.pivot_mm
        return _answer([f"{a}={_number(float(pivot[self.s.pivot_axes.index(a)]))}" for a in axes])

    def _err(self, args: list[str]) -> str:
        code, self.s.error = self.s.error, 0
        return f"{code}\n"

    def _halt(self, args: list[str]) -> None:
        here = self.s.position()
        self.s.bench.move(here)
        self.s.move_started = time.monotonic() - self.s.move_time_s
        self.fail(ERR_STOP)

    def _vls(self, args: list[str]) -> None:
        try:
            velocity = float(args[0]) if len(args) == 1 else -1.0
        except ValueError:
            velocity = -1.0
        if velocity <= 0.0:
            self.fail(ERR_PARAM_SYNTAX)
            return
        self.s.velocity = velocity

    def _dio(self, args: list[str]) -> None:
        pairs = _pairs(args)
        if pairs is None:
            self.fail(ERR_PARAM_SYNTAX)
            return
        for line, value in pairs:
            number = int(line)
            if value and not self.s.dio.get(number, 0):
                self.s.dio_pulses[number] = self.s.dio_pulses.get(number, 0) + 1
            self.s.dio[number] = int(bool(value))

    def _qdio(self, args: list[str]) -> str:
        lines = [int(a) for a in args] or sorted(self.s.dio) or [1]
        return _answer([f"{n}={self.s.dio.get(n, 0)}" for n in lines])

    def _tav(self, args: list[str]) -> str | None:
        try:
            channels = [int(a) for a in args] or list(range(1, len(self.s.bench.sensor_ids) + 1))
            values = [self.s.bench.read_mm(c) for c in channels]
        except ValueError:
            self.fail(ERR_INVALID_ANALOG_INPUT)
            return None
        return _answer([f"{c}={v:.7f}" for c, v in zip(channels, values, strict=True)])


def _split_commands(buffer: str) -> tuple[list[str], str]:
    """Complete commands in ``buffer`` (LF-terminated lines, single control characters)."""
    commands: list[str] = []
    current = ""
    for char in buffer:
        if char == "\n":
            commands.append(current.strip("\r"))
            current = ""
        elif char in ("\x05", "\x07", "\x18") and not current:
            commands.append(char)
        else:
            current += char
    return commands, current


class _Handler(socketserver.BaseRequestHandler):
    server: _Server

    def handle(self) -> None:
        state = self.server.state
        interpret = _Interpreter(state)
        pending = ""
        sock: socket.socket = self.request
        while True:
            try:
                data = sock.recv(4096)
            except OSError:
                return
            if not data:
                return
            commands, pending = _split_commands(pending + data.decode("cp1252"))
            for command in commands:
                with state.lock:
                    state.log.append(command)
                    try:
                        answer = interpret(command)
                    except _Dropped:
                        sock.close()
                        return
                if answer is not None:
                    try:
                        sock.sendall(answer.encode("cp1252"))
                    except OSError:
                        return


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], state: _State) -> None:
        self.state = state
        super().__init__(address, _Handler)


class TwinController:
    """The twin controller: start it, connect PIPython to :attr:`port`, stop it.

    Parameters
    ----------
    bench : TwinBench
    workspace : Workspace, optional
    faults : Faults, optional
    pivot_axes : {"RST", "XYZ"}
        The axis letters the controller accepts for ``SPI``/``SPI?``.
    move_time_s : float
        How long a move takes (``ONT?`` answers 0 meanwhile).
    host, port : str, int
        Loopback and port 0 (the system picks a free port) by default.
    """

    def __init__(
        self,
        bench: TwinBench,
        *,
        workspace: Workspace | None = None,
        faults: Faults | None = None,
        pivot_axes: str = "RST",
        move_time_s: float = 0.0,
        host: str = "127.0.0.1",
        port: int = 0,
    ) -> None:
        if pivot_axes not in ("RST", "XYZ"):
            raise ValueError(f"pivot_axes must be 'RST' or 'XYZ', got {pivot_axes!r}")
        letters = PIVOT_AXES_RST if pivot_axes == "RST" else PIVOT_AXES_XYZ
        self.state = _State(
            bench=bench,
            workspace=workspace or Workspace(),
            faults=faults or Faults(),
            pivot_axes=letters,
            move_time_s=move_time_s,
        )
        self._server = _Server((host, port), self.state)
        self._thread: threading.Thread | None = None

    @property
    def host(self) -> str:
        return str(self._server.server_address[0])

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    @property
    def log(self) -> list[str]:
        """Every command line received so far (a copy)."""
        with self.state.lock:
            return list(self.state.log)

    def mnemonics(self) -> list[str]:
        """The mnemonic of every command received, in order (``#24`` for chr(24) …)."""
        names = {"\x05": "#5", "\x07": "#7", "\x18": "#24"}
        return [names.get(line, line.split(" ")[0].upper()) for line in self.log if line.strip()]

    def start(self) -> TwinController:
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="gcs-twin", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> TwinController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
