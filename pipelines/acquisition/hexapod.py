"""The hexapod adapter, written against PIPython's API (PI's own GCS client).

PIPython's calls used, and the GCS command each sends (pipython/pidevice/common/
gcsbasecommands.py; after every command and query PIPython sends ``ERR?`` and raises
``GCSError`` on a non-zero answer):

======================================  =========================================================
``PISocket(host, port)``                TCP/IP link (``ConnectTCPIP``); ``GCSDevice(gateway=…)``
                                        then asks ``CSV?`` and ``*IDN?`` (GCS 2 or 3.0 device)
``qIDN()``                              ``*IDN?``
``qERR()``                              ``ERR?`` (without raising): the preamble's error check
``qSVO()``, ``qFRF()``                  ``SVO?``, ``FRF?``: servo on and referenced, every axis
``VLS(v)``                              ``VLS v``: platform velocity (C-887: mm/s)
``qSPI(axes)``, ``SPI(axes, values)``   ``SPI? R S T`` / ``SPI R cx S cy T cz`` (or X Y Z)
``qVMO(axes, values)``                  ``VMO? X … W …``: would this pose be reachable? (1/0)
``MOV(axes, values)``                   ``MOV X … Y … Z … U … V … W …``
``pitools.waitontarget(dev)``           ``SVO?`` once, then ``ONT?`` until every axis is on target
``qPOS()``                              ``POS?``: the measured pose written to poses.csv
``DIO(line, state)``                    ``DIO n 1`` then ``DIO n 0``: a trigger pulse for the DAQ
``HLT(noraise=True)``, ``STP(…)``       stop every axis (error 10 masked): Ctrl-C, SIGTERM, faults
======================================  =========================================================

On a bench with PI's GCS library installed, ``GCSDevice().ConnectTCPIP(host, port)`` is
equivalent; the gateway form needs no PI library and is what runs here.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from pipelines.acquisition.bench import AXES
from pipelines.errors import MicrodispError

DEFAULT_PORT = 50000  # PI controllers' GCS TCP port
PIVOT_TOL_MM = 1e-4  # SPI? must give back the plan's pivot within this [mm]


class AcquisitionError(MicrodispError):
    """The controller or the DAQ refused or failed; the message says which command and why."""


class Hexapod(Protocol):
    """What the acquisition loop needs from a hexapod (PI axis order X Y Z U V W)."""

    def identify(self) -> str: ...
    def preamble(self, velocity: float | None) -> None: ...
    def check_pivot(self, pivot_mm: NDArray[np.float64], pivot_axes: str) -> None: ...
    def reachable(self, xyzuvw: NDArray[np.float64]) -> bool: ...
    def move(self, xyzuvw: NDArray[np.float64]) -> None: ...
    def position(self) -> NDArray[np.float64]: ...
    def trigger(self, line: int) -> None: ...
    def halt(self) -> None: ...
    def close(self) -> None: ...


def parse_host(text: str) -> tuple[str, int]:
    """``HOST[:PORT]`` → (host, port), port 50000 when not given."""
    host, _, port = text.rpartition(":") if ":" in text else (text, "", "")
    if not host:
        raise AcquisitionError(f"--hexapod must be HOST[:PORT], got {text!r}")
    try:
        number = int(port) if port else DEFAULT_PORT
    except ValueError:
        raise AcquisitionError(f"--hexapod port must be a number, got {port!r}") from None
    if not 0 < number < 65536:
        raise AcquisitionError(f"--hexapod port must be 1 … 65535, got {number}")
    return host, number


@dataclass
class PIHexapod:
    """A C-887-class hexapod through PIPython (module docstring).

    Parameters
    ----------
    host, port : str, int
    timeout_s : float
        On-target wait limit per move [s].
    link_timeout_ms : int
        How long an answer may take (PIPython's default 7,000 ms): a dead link shows as a
        timeout (GCS error -7) after this.
    """

    host: str
    port: int = DEFAULT_PORT
    timeout_s: float = 60.0
    polldelay_s: float = 0.005
    link_timeout_ms: int = 7000

    def __post_init__(self) -> None:
        self._device: Any = None

    def connect(self) -> PIHexapod:
        from pipython import GCSDevice, GCSError
        from pipython.pidevice.interfaces.pisocket import PISocket

        try:
            gateway = PISocket(self.host, self.port)
            gateway.settimeout(self.link_timeout_ms)
            self._device = GCSDevice(gateway=gateway)
        except (OSError, GCSError) as error:
            raise AcquisitionError(
                f"cannot connect to the hexapod controller at {self.host}:{self.port}: {error}"
            ) from error
        return self

    @property
    def device(self) -> Any:
        if self._device is None:
            raise AcquisitionError("the hexapod is not connected")
        return self._device

    def _call(self, what: str, *args: Any, **kwargs: Any) -> Any:
        from pipython import GCSError

        try:
            return getattr(self.device, what)(*args, **kwargs)
        except GCSError as error:
            if int(error.val) < 0:  # PIPython's own codes: the interface, not the controller
                raise AcquisitionError(
                    f"link to the controller lost during {what} (GCS error {error})"
                ) from error
            raise AcquisitionError(f"controller refused {what}: GCS error {error}") from error
        except OSError as error:
            raise AcquisitionError(f"link to the controller lost during {what}: {error}") from error

    def identify(self) -> str:
        return str(self._call("qIDN")).strip()

    def preamble(self, velocity: float | None) -> None:
        """``ERR?`` = 0, servo on and referenced on every axis, then ``VLS`` if given."""
        code = int(self._call("qERR"))
        if code:
            raise AcquisitionError(
                f"the controller reports error {code} before the run (ERR?); clear it first"
            )
        for query, state in (("qSVO", "servo on (SVO?)"), ("qFRF", "referenced (FRF?)")):
            answer = self._call(query, list(AXES))
            off = [axis for axis in AXES if not answer.get(axis)]
            if off:
                raise AcquisitionError(f"axes {off} are not {state}")
        if velocity is not None:
            self._call("VLS", float(velocity))

    def check_pivot(self, pivot_mm: NDArray[np.float64], pivot_axes: str) -> None:
        """The controller's pivot (``SPI?``) must be the plan's; set it at zero rotation if not."""
        letters = list(pivot_axes)
        current = self._call("qSPI", letters)
        got = np.array([float(current[a]) for a in letters])
        if np.all(np.abs(got - pivot_mm) <= PIVOT_TOL_MM):
            return
        self.move(np.array([*self.position()[:3], 0.0, 0.0, 0.0]))
        self._call("SPI", letters, [float(v) for v in pivot_mm])
        current = self._call("qSPI", letters)
        got = np.array([float(current[a]) for a in letters])
        if np.any(np.abs(got - pivot_mm) > PIVOT_TOL_MM):
            raise AcquisitionError(
                f"SPI? gives the pivot {got.tolist()} mm after SPI {pivot_mm.tolist()} mm"
            )

    def reachable(self, xyzuvw: NDArray[np.float64]) -> bool:
        return bool(self._call("qVMO", list(AXES), [float(v) for v in xyzuvw]))

    def move(self, xyzuvw: NDArray[np.float64]) -> None:
        from pipython import GCSError, pitools

        self._call("MOV", list(AXES), [float(v) for v in xyzuvw])
        try:
            pitools.waitontarget(
                self.device, axes=list(AXES), timeout=self.timeout_s, polldelay=self.polldelay_s
            )
        except (GCSError, SystemError) as error:
            raise AcquisitionError(f"the hexapod did not reach its target: {error}") from error
        except OSError as error:
            raise AcquisitionError(f"link to the controller lost while moving: {error}") from error

    def position(self) -> NDArray[np.float64]:
        answer = self._call("qPOS", list(AXES))
        return np.array([float(answer[a]) for a in AXES])

    def trigger(self, line: int) -> None:
        self._call("DIO", [line], [True])
        self._call("DIO", [line], [False])

    def halt(self) -> None:
        """``HLT`` then ``STP``; never raises (it runs on the way out of an interruption)."""
        if self._device is None:
            return
        for command in ("HLT", "STP"):  # both, whatever state the link is in
            with contextlib.suppress(Exception):
                getattr(self._device, command)(noraise=True)

    def close(self) -> None:
        if self._device is not None:
            close_device(self._device)
            self._device = None


def close_device(device: Any) -> None:
    """Close a PIPython GCSDevice on a PISocket once and for all.

    ``_cleanup`` unregisters the device's connection callback, which PIPython keeps in a
    class-wide list (a closed device would otherwise be called when the next link opens); the
    closed gateway's close becomes a no-op, else GCSDevice.__del__ closes the socket again and
    prints an ignored OSError.
    """
    gateway = device.gcsdevice.dll
    with contextlib.suppress(OSError):
        device._cleanup()
    gateway.close = gateway.unload = lambda: None
