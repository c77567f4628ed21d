"""Scenarios of the digital twin: which truths, which pose design, which error sources.

Every error source is a setting that can be zero. ``SCENARIOS`` maps a scenario name to a frozen
:class:`Scenario`; :func:`pipelines.simulation.twin.simulate` turns one into a dataset.

How instrument specifications map to the σ used here
----------------------------------------------------
- Hexapod (PI H-811): the repeatability 0.15 µm / 3 µrad is used as the per-axis standard
  deviation of the actual pose about the commanded (logged) one.
- Eddy-current probe (Kaman KD2306-4SB, repeatability within 7 µm): Gaussian reading noise of
  standard deviation ``sensor_sigma_um`` (2 µm by default, so ±3σ stays within 7 µm).
- Laser tracker MPE ±(a + b·L), L the tracker-to-point distance in m: the MPE is read as a
  ≈95 % bound, so the per-axis standard deviation is σ(L) = (a + b·L) / 2 (MPE ≈ 2σ). The
  tracker's file column ``u_mm`` carries exactly this σ.
- CMM: Gaussian noise of ``cmm_sigma_um`` per coordinate on every probed point.
"""

from dataclasses import dataclass, field, replace
from typing import Literal

from pipelines.simulation.instruments import NonlinearityShape

PoseDesign = Literal["paper-grid", "random"]
TimeFormat = Literal["seconds", "iso"]
PlaneFormat = Literal["plane", "points"]
TableFormat = Literal["csv", "parquet"]


@dataclass(frozen=True)
class ErrorBudget:
    """The error sources of the twin; each can be switched off by setting it to zero / False.

    Attributes
    ----------
    pose_rotation_sigma_urad : float
        σ per rotation axis of the actual hexapod pose about the commanded one [µrad].
    pose_translation_sigma_um : float
        σ per translation axis of the actual hexapod pose [µm].
    sensor_sigma_um : float
        σ of the Gaussian reading noise of every probe [µm].
    nonlinearity_um : float
        Amplitude of the smooth reading-dependent error A·sin(2π(δ − r0)/(r1 − r0) + φ) [µm],
        r0, r1 the probe's physical range, φ a random phase per sensor.
    flatness_pv_um : float
        Peak-to-valley bound of the smooth surface error of the calibration plane [µm].
    saturation : bool
        Whether readings beyond the probe's physical range clip at its limits.
    tracker_mpe_um : tuple of float
        Laser-tracker MPE (a [µm], b [µm/m]) of ±(a + b·L); σ = MPE / 2 per axis. (0, 0) = exact.
    cmm_sigma_um : float
        σ per coordinate of the CMM points (datum holes, plane points, validation planes) [µm].
    nonlinearity_shape : {"sine", "cubic"}
        Shape of the non-linearity of amplitude ``nonlinearity_um``: the sine above, or the
        cubic A (u³ − 3u/5) / (2/5) over the physical range (zero mean and slope over the range,
        ±A at its ends; :mod:`pipelines.simulation.systematic`).
    plane_form_um : float
        Peak |h| of each station's plane form over the CMM patch [µm]: a seeded polynomial of
        degrees 2–3 in the plane's frame, added to ``flatness_pv_um``'s surface; it enters the
        readings through the height at the beam's spot and the CMM points of plane_points.csv.
    glitch_fraction : float
        Fraction of calibration readings hit by a glitch [-].
    glitch_range_um : tuple of float
        A glitch offsets a reading by ± U(a, b) [µm].
    blunder_hole_mm : float
        Length of a blunder on one datum hole's tracker reading, in a seeded random direction
        per station [mm].
    blunder_hole_id : str
        Which hole has the blunder.
    """

    pose_rotation_sigma_urad: float = 3.0
    pose_translation_sigma_um: float = 0.15
    sensor_sigma_um: float = 2.0
    nonlinearity_um: float = 3.0
    flatness_pv_um: float = 2.5
    saturation: bool = True
    tracker_mpe_um: tuple[float, float] = (15.0, 6.0)
    cmm_sigma_um: float = 1.0
    nonlinearity_shape: NonlinearityShape = "sine"
    plane_form_um: float = 0.0
    glitch_fraction: float = 0.0
    glitch_range_um: tuple[float, float] = (50.0, 300.0)
    blunder_hole_mm: float = 0.0
    blunder_hole_id: str = "H2"


NO_ERRORS = ErrorBudget(
    pose_rotation_sigma_urad=0.0,
    pose_translation_sigma_um=0.0,
    sensor_sigma_um=0.0,
    nonlinearity_um=0.0,
    flatness_pv_um=0.0,
    saturation=False,
    tracker_mpe_um=(0.0, 0.0),
    cmm_sigma_um=0.0,
)


@dataclass(frozen=True)
class Scenario:
    """Everything the twin needs besides the seed.

    Attributes
    ----------
    name : str
        Scenario name; also the dataset id written to dataset.toml.
    description : str
        Free text for dataset.toml.
    design : {"paper-grid", "random"}
        Pose design: the paper's 525-pose grid or uniformly random poses in the same box.
    n_random_poses : int
        Number of poses per repeat for the random design.
    repeats : int
        Calibration runs per sensor (the paper: 100).
    samples_per_pose : int
        Readings logged per commanded pose (DAQ oversampling; independent probe noise each).
    pivot_mm : tuple of float
        Hexapod rotation centre c in CPCS [mm] (method.md §2).
    probe_range_mm : tuple of float
        Physical range of the probe [mm]; saturation clips to it.
    usable_range_mm : tuple of float
        Measurable window written to sensors.csv (range_min_mm, range_max_mm) [mm].
    sensor_jitter_mm, sensor_jitter_deg : float
        σ of the seeded deviation of each sensor's true O [mm] / t [°] from its nominal value.
    errors : ErrorBudget
        The error sources.
    n_datum_holes : int
        Datum holes on the end effector (3 … 8).
    tracker_position_wcs_mm : tuple of float
        Where the laser tracker stands in WCS [mm]; sets the distances in its MPE.
    n_validation_poses, validation_readings_per_pose : int
        CMM accuracy test: poses per sensor and readings per pose (0 poses = no validation).
    monitoring : bool
        Whether to write monitoring/ (the six assembly stages of Table 4).
    stage_duration_s, stage_gap_s, sample_period_s : float
        Monitoring timeline [s].
    vibration_frequency_hz : float
        Frequency of the vibration during a stage [Hz].
    time_format : {"seconds", "iso"}
        Monitoring time as elapsed seconds or ISO-8601 UTC timestamps.
    plane_format : {"plane", "points"}
        calibration/plane.csv (fitted CMM plane per station) or plane_points.csv (raw CMM points).
    poses_format : {"csv", "parquet"}
        File format of calibration/poses.
    positioners : bool
        The 13 sensors of three positioners (pipelines.simulation.positioners) instead of the
        paper's six: rigid motions per stage, tilted target faces, warming brackets,
        temperatures.csv and positioners.csv.
    declares_type_b : bool
        Whether dataset.toml gets the [uncertainty] table the error budget implies
        (:func:`pipelines.simulation.twin.declared_uncertainty`); False: nothing is declared, as
        in a dataset whose operator stated no instrument specification (the run then takes the
        instrument-class defaults of docs/uncertainty.md).
    """

    name: str
    description: str
    design: PoseDesign = "paper-grid"
    n_random_poses: int = 400
    repeats: int = 3
    samples_per_pose: int = 1
    pivot_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    probe_range_mm: tuple[float, float] = (0.0, 4.0)
    usable_range_mm: tuple[float, float] = (0.4, 3.6)
    sensor_jitter_mm: float = 0.5
    sensor_jitter_deg: float = 0.5
    errors: ErrorBudget = field(default_factory=ErrorBudget)
    n_datum_holes: int = 5
    tracker_position_wcs_mm: tuple[float, float, float] = (-4500.0, 0.0, 1500.0)
    n_validation_poses: int = 8
    validation_readings_per_pose: int = 5
    monitoring: bool = True
    stage_duration_s: float = 90.0
    stage_gap_s: float = 5.0
    sample_period_s: float = 0.5
    vibration_frequency_hz: float = 0.2
    time_format: TimeFormat = "seconds"
    plane_format: PlaneFormat = "plane"
    poses_format: TableFormat = "csv"
    positioners: bool = False
    declares_type_b: bool = True


_DEMO = Scenario(
    name="demo",
    description=(
        "Demo dataset of the microdisp digital twin: the paper's six sensors and pose grid, "
        "3 repeats, the full error budget, CMM validation, 5 datum holes, six assembly stages."
    ),
)

#: A bench with a real bench's error sources and no Type B declared: a ±12 µm sensor
#: non-linearity (the twin's sine, a random phase per sensor: its shape is not one of the
#: budget's polynomials), a plane flat to 1.5 µm PV, the tracker's MPE 15 µm + 6 µm/m, the
#: hexapod's and the probe's noise, the paper's grid, three repeats, no saturation.
_REALISTIC = replace(
    _DEMO,
    name="realistic",
    description=(
        "Realistic bench, nothing declared: sensor non-linearity ±12 µm, plane flat to 1.5 µm "
        "PV, tracker MPE 15 µm + 6 µm/m, hexapod and reading noise, the paper's grid, 3 repeats, "
        "no [uncertainty] in dataset.toml (the run's instrument-class defaults apply)."
    ),
    errors=replace(
        ErrorBudget(),
        nonlinearity_um=12.0,
        flatness_pv_um=1.5,
        saturation=False,
        tracker_mpe_um=(15.0, 6.0),
    ),
    declares_type_b=False,
)

SCENARIOS: dict[str, Scenario] = {
    "demo": _DEMO,
    "noise-free": replace(
        _DEMO,
        name="noise-free",
        description="Digital twin with every error source at zero: readings are exact.",
        repeats=1,
        errors=NO_ERRORS,
    ),
    "noise-only": replace(
        _DEMO,
        name="noise-only",
        description=(
            "Digital twin with random noise only (hexapod pose, probe, tracker and CMM noise); "
            "no non-linearity, no flatness error, no saturation."
        ),
        errors=replace(ErrorBudget(), nonlinearity_um=0.0, flatness_pv_um=0.0, saturation=False),
    ),
    "paper": replace(
        _DEMO,
        name="paper",
        description=(
            "The paper's set-up: 525-pose grid, 100 repeats, full error budget, 20 validation "
            "poses, long assembly stages with ISO-8601 timestamps."
        ),
        repeats=100,
        n_validation_poses=20,
        stage_duration_s=600.0,
        stage_gap_s=30.0,
        time_format="iso",
    ),
    "pivot": replace(
        _DEMO,
        name="pivot",
        description="Demo set-up with the hexapod pivot moved to (15, -60, 110) mm in CPCS.",
        pivot_mm=(15.0, -60.0, 110.0),
    ),
    "random-design": replace(
        _DEMO,
        name="random-design",
        description="Demo set-up with 400 uniformly random poses per repeat instead of the grid.",
        design="random",
    ),
    "plane-points": replace(
        _DEMO,
        name="plane-points",
        description="Demo set-up delivering raw CMM plane points and Parquet poses.",
        plane_format="points",
        poses_format="parquet",
    ),
    "positioners": replace(
        _DEMO,
        name="positioners",
        description=(
            "Positioners (docs/method.md §9): 13 sensors on 3 positioners (3 sensors, "
            "translation; 6 in a 3-2-1 layout, rigid; 4 with one target face tilted 12°), rigid "
            "motions per stage from exact beam–face intersections, brackets warming by up to "
            "2.5 K; one calibration run per sensor, readings noise and full error budget."
        ),
        repeats=1,
        positioners=True,
    ),
    "planning": replace(
        _DEMO,
        name="planning",
        description=(
            "Pose planning set-up (docs/planning.md): reading and hexapod noise, plane form error "
            "(2.5 µm PV flatness and a 2 µm polynomial form per station), no non-linearity, no "
            "saturation; the paper's grid with 5 samples per pose (2,625 samples), one run, no "
            "monitoring. simulate --plan replaces the grid by a plan's poses."
        ),
        repeats=1,
        samples_per_pose=5,
        monitoring=False,
        errors=replace(
            ErrorBudget(),
            nonlinearity_um=0.0,
            saturation=False,
            flatness_pv_um=2.5,
            plane_form_um=2.0,
        ),
    ),
    "realistic": _REALISTIC,
    "realistic-planned": replace(
        _REALISTIC,
        name="realistic-planned",
        description=(
            "The realistic bench (non-linearity ±12 µm, plane flat to 1.5 µm PV, tracker MPE "
            "15 µm + 6 µm/m, nothing declared) executing a planned design: simulate --plan "
            "replaces the grid by the plan's poses (without a plan: the paper's grid)."
        ),
    ),
}
