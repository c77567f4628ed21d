"""Method robust from the moment matrix against the samples' own Gauss–Newton (robust_reference).

The moment-matrix fit (docs/robust.md, "Algorithm") solves each weighted least-squares problem
with h frozen at the beam's spot and refreshes h until it stops moving, and takes Newton steps
in IRLS; the reference takes one Gauss–Newton step over the samples per reweighting, every trial
evaluated over the samples, to much tighter tolerances. Both have the same fixed point, so they
must agree to far below any metrological meaning, and make the same discrete choices: the order
by BIC, the refusals, the outliers.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

from pipelines.calibration.robust import calibrate_robust

sys.path.insert(0, str(Path(__file__).parent))
from robust_reference import reference_fit
from robust_twin import WINDOW_MM, large_tilt_samples

FAST_PATH_ATOL_UM = 1e-6  # O [µm]; measured ≤ 8.4e-9 µm on these twins
FAST_PATH_ATOL_URAD = 1e-4  # t [µrad]; measured ≤ 5.8e-6 µrad
FAST_PATH_ATOL_COEFFICIENT = 1e-10  # c_k [mm^(1−k)]; measured ≤ 2e-15
FAST_PATH_RTOL_SD = 1e-8  # standard uncertainties of O, t and c_k [-]; measured ≤ 2.4e-10
FAST_PATH_ATOL_BIC = 1e-5  # BIC [-]; measured ≤ 1.1e-9
pytestmark = pytest.mark.slow  # ≈ 10 s: the reference converges linearly, to tight tolerances


@pytest.mark.parametrize(
    ("seed", "n_poses", "form_um", "glitches", "flat"),
    [
        (11, 6000, 3.0, 0.01, False),  # 3 µm form, cubic ±10 µm, 1 % glitches: order 3
        (12, 3000, 0.0, 0.02, True),  # flat plane (no surface), cubic, 2 % glitches: order 3
        (13, 150, 3.0, 0.02, False),  # a small design (order 0): the curvature of ‖t‖ = 1 matters
    ],
)
def test_moment_fit_equals_the_samples_gauss_newton(
    seed: int, n_poses: int, form_um: float, glitches: float, flat: bool
) -> None:
    s = large_tilt_samples(
        seed, n_poses=n_poses, nonlinearity_um=10.0, form_um=form_um, glitch_fraction=glitches
    )
    geometry = s.flat_geometry if flat else s.geometry
    fast = calibrate_robust(
        s.normals, s.offsets_mm, s.delta_mm, range_mm=WINDOW_MM, geometry=geometry
    )
    reference = reference_fit(s.normals, s.offsets_mm, s.delta_mm, WINDOW_MM, geometry)
    assert fast.characteristic is not None
    assert fast.characteristic.order == reference.order
    np.testing.assert_array_equal(fast.outlier_mask, reference.outliers)
    assert fast.n_outliers > 0
    np.testing.assert_allclose(
        fast.origin_mm * 1e3, reference.origin_mm * 1e3, rtol=0, atol=FAST_PATH_ATOL_UM
    )
    np.testing.assert_allclose(
        fast.direction * 1e6, reference.direction * 1e6, rtol=0, atol=FAST_PATH_ATOL_URAD
    )
    np.testing.assert_allclose(
        fast.characteristic.coefficients,
        reference.coefficients,
        rtol=0,
        atol=FAST_PATH_ATOL_COEFFICIENT,
    )
    np.testing.assert_allclose(
        np.sqrt(np.diag(fast.covariance)),
        np.sqrt(np.diag(reference.covariance)),
        rtol=FAST_PATH_RTOL_SD,
    )
    np.testing.assert_allclose(
        fast.characteristic.sd_coefficients,
        np.sqrt(np.diag(reference.coefficient_covariance)),
        rtol=FAST_PATH_RTOL_SD,
    )
    assert fast.characteristic.bic.keys() == reference.bic.keys()
    for order, value in reference.bic.items():
        assert fast.characteristic.bic[order] == pytest.approx(value, abs=FAST_PATH_ATOL_BIC)
