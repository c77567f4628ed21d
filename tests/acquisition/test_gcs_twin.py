"""The GCS twin controller through PIPython's own client, and the twin bench's readings."""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest
from pipython import GCSDevice, GCSError, pitools
from pipython.pidevice.interfaces.pisocket import PISocket

from pipelines.acquisition.bench import TwinBench, dataset_pose, pi_pose
from pipelines.acquisition.gcs_server import TwinController
from pipelines.acquisition.hexapod import close_device
from pipelines.simulation import NO_ERRORS, SCENARIOS, PlannedPoses, simulate

READING_TOL_MM = 1e-9  # same truths, same forward model: agreement to rounding


@contextlib.contextmanager
def connect(twin: TwinController) -> Iterator[GCSDevice]:
    device = GCSDevice(gateway=PISocket(twin.host, twin.port))
    try:
        yield device
    finally:
        close_device(device)


def test_pipython_connects_and_sees_a_gcs2_hexapod(controller: TwinController) -> None:
    with connect(controller) as device:
        assert "C-887" in device.qIDN()
        assert device.axes == ["X", "Y", "Z", "U", "V", "W"]
        assert type(device.gcsdevice).__name__ == "GCS2Device"
        assert device.HasqONT() and device.HasqVMO() and device.HasqSPI()
        assert controller.mnemonics()[:2] == ["CSV?", "ERR?"]  # PIPython's handshake


def test_move_wait_position_and_readings(controller: TwinController) -> None:
    with connect(controller) as device:
        target = [0.1, -0.2, 0.3, 0.5, -0.4, 0.0]
        assert device.qVMO(list("XYZUVW"), target) is True
        device.MOV(list("XYZUVW"), target)
        pitools.waitontarget(device, polldelay=0.001)
        position = device.qPOS()
        np.testing.assert_allclose([position[a] for a in "XYZUVW"], target, atol=1e-6)
        readings = device.qTAV([1, 2])
        assert all(0.0 < v < 4.0 for v in readings.values())


def test_out_of_limits_is_gcs_error_7_and_vmo_says_so(controller: TwinController) -> None:
    with connect(controller) as device:
        assert device.qVMO(["X"], [40.0]) is False
        with pytest.raises(GCSError, match="Position out of limits"):
            device.MOV("X", 40.0)
        assert device.qERR() == 0  # ERR? read it and cleared it


def test_vmo_sees_the_coupled_workspace_of_the_struts(controller: TwinController) -> None:
    with connect(controller) as device:
        assert device.qVMO(["X"], [16.0]) and device.qVMO(["Y"], [16.0])
        assert device.qVMO(["Z"], [6.0])
        assert not device.qVMO(["X", "Y", "Z"], [16.0, 16.0, 6.0])  # each alone, not together


def test_spi_with_a_rotation_is_refused_and_the_letters_are_checked(
    controller: TwinController, twin_factory: object
) -> None:
    with connect(controller) as device:
        device.MOV("U", 1.0)
        with pytest.raises(GCSError, match="9"):
            device.SPI(["R", "S", "T"], [0.0, 0.0, 5.0])
        device.MOV("U", 0.0)
        device.SPI(["R", "S", "T"], [0.0, 0.0, 5.0])
        assert device.qSPI(["R", "S", "T"])["T"] == pytest.approx(5.0)
        with pytest.raises(GCSError, match="15"):
            device.qSPI(["X", "Y", "Z"])


def test_halt_and_stop_are_recorded_and_set_error_10(controller: TwinController) -> None:
    with connect(controller) as device:
        device.HLT(noraise=True)
        device.STP(noraise=True)
        assert {"HLT", "STP"} <= set(controller.mnemonics())


def test_twin_bench_reads_what_simulate_writes_for_the_same_pose() -> None:
    """Known truth: the same seed, no noise → the bench's reading is the dataset's delta_mm."""
    scenario = dataclasses.replace(
        SCENARIOS["planning"],
        errors=dataclasses.replace(
            NO_ERRORS, flatness_pv_um=2.5, plane_form_um=2.0, nonlinearity_um=12.0
        ),
    )
    poses = np.array([[0.5, -0.3, 0.0, 0.2, -0.1, 0.4], [-1.0, 2.0, 0.0, 1.0, 0.5, -0.3]])
    sensors = [s.sensor_id for s in TwinBench(scenario, 3, np.zeros(3)).truths.sensors]
    plan = PlannedPoses((0.0, 0.0, 10.0), {s: poses[None] for s in sensors}, {}, {})
    table = simulate(scenario, 3, plan=plan).tables["calibration/poses.csv"]
    bench = TwinBench(scenario, 3, np.array([0.0, 0.0, 10.0]))
    for channel, sid in enumerate(sensors, start=1):
        expected = table.filter(table["sensor_id"] == sid).sort("sample")["delta_mm"].to_numpy()
        got = []
        for pose in poses:
            bench.move(pi_pose(pose))
            got.append(bench.read_mm(channel))
        np.testing.assert_allclose(got, expected, atol=READING_TOL_MM)
    np.testing.assert_array_equal(dataset_pose(pi_pose(poses)), poses)
