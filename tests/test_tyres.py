"""The vectorised Pacejka tyre against CommonRoad's scalar tire_model, its sign conventions and its edge cases."""

import warnings

import numpy as np
import pytest
import vehiclemodels.utils.tire_model as tm
from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

from mjx_vehicle.tyres import (
    MagicFormula,
    TyreParams,
    combined_forces,
    lateral_combined,
    lateral_pure,
    longitudinal_combined,
    longitudinal_pure,
)

P = TyreParams.from_commonroad(2)
LIB = setup_vehicle_parameters(vehicle_id=2).tire
TOL = {"rtol": 1e-12, "atol": 1e-9}

# The grid as broadcastable arrays: kappa (K, 1, 1, 1), alpha (1, A, 1, 1), F_z (1, 1, 3, 1), gamma (1, 1, 1, 3).
KAPPA, ALPHA, FZ, GAMMA = np.ix_(
    np.linspace(-1, 1, 41), np.linspace(-0.6, 0.6, 25), [500.0, 3000.0, 6000.0], [0.0, 0.02, -0.02]
)
K, A, Z, G = np.broadcast_arrays(KAPPA, ALPHA, FZ, GAMMA)  # the same, each of the full grid's shape
SHAPE = K.shape


def library_chain():
    """CommonRoad's scalar functions on every grid point, chained as vehicle_dynamics_mb does."""
    out = np.empty((5, *SHAPE))
    for idx in np.ndindex(SHAPE):
        k, a, fz, g = float(K[idx]), float(A[idx]), float(Z[idx]), float(G[idx])
        fx0 = tm.formula_longitudinal(k, g, fz, LIB)
        fy0, mu_y = tm.formula_lateral(a, g, fz, LIB)
        fx = tm.formula_longitudinal_comb(k, a, fx0, LIB)
        fy = tm.formula_lateral_comb(k, a, g, mu_y, fz, fy0, LIB)
        out[(slice(None), *idx)] = fx0, fy0, mu_y, fx, fy
    return out


LIB_FX0, LIB_FY0, LIB_MU_Y, LIB_FX, LIB_FY = library_chain()


def test_pure_slip_matches_the_library():
    np.testing.assert_allclose(longitudinal_pure(K, G, Z, P), LIB_FX0, **TOL)
    fy0, mu_y = lateral_pure(A, G, Z, P)
    np.testing.assert_allclose(fy0, LIB_FY0, **TOL)
    np.testing.assert_allclose(mu_y, LIB_MU_Y, **TOL)


def test_combined_slip_matches_the_library_given_its_pure_slip_inputs():
    np.testing.assert_allclose(longitudinal_combined(K, A, LIB_FX0, P), LIB_FX, **TOL)
    np.testing.assert_allclose(lateral_combined(K, A, G, LIB_MU_Y, Z, LIB_FY0, P), LIB_FY, **TOL)


def test_combined_forces_equals_the_multibody_chain_and_broadcasts():
    fx, fy = combined_forces(KAPPA, ALPHA, FZ, P, gamma=GAMMA)
    assert fx.shape == fy.shape == SHAPE
    np.testing.assert_allclose(fx, LIB_FX, **TOL)
    np.testing.assert_allclose(fy, LIB_FY, **TOL)


def test_sign_conventions():
    fx, _ = combined_forces(np.array([-0.05, 0.05]), 0.0, 3000.0, P)
    assert fx[0] > 1000 and fx[1] < -1000  # driving slip (s < 0) pushes forward, braking slip pulls back
    _, fy = combined_forces(0.0, np.array([0.05, -0.05]), 3000.0, P)
    assert fy[0] < -1000 and fy[1] > 1000  # positive alpha gives a negative (rightward) lateral force
    assert lateral_pure(0.0, 0.0, 3000.0, P)[0] == 0.0  # no shifts at zero camber


@pytest.mark.parametrize("fz", [500.0, 3000.0, 6000.0])
def test_lateral_force_peaks_near_mu_fz(fz):
    alpha = np.linspace(0.0, 0.6, 601)
    _, fy = combined_forces(0.0, alpha, fz, P)
    peak = np.argmax(np.abs(fy))
    assert 0.1 <= alpha[peak] <= 0.25
    assert 1.0 <= abs(fy[peak]) / fz <= 1.1


def test_unloaded_wheel_gives_exact_zeros_without_warnings():
    k, a = np.meshgrid(np.linspace(-1, 1, 11), np.linspace(-0.6, 0.6, 7))
    fz = np.array([0.0, -200.0, 3000.0])[:, None, None]
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        fx, fy = combined_forces(k, a, fz, P, gamma=0.02)
        scalar = combined_forces(0.1, 0.1, 0.0, P)
    assert np.all(fx[:2] == 0.0) and np.all(fy[:2] == 0.0)
    assert np.all(np.isfinite(fx)) and np.abs(fy[2]).max() > 1000
    assert scalar == (0.0, 0.0)


def test_mu_scale_is_pacejkas_lambda_mu_peaks_scale_and_the_slip_stiffness_stays():
    alpha = np.linspace(0.0, 0.5, 2001)
    kappa = np.linspace(-0.5, 0.0, 2001)
    for mu in (0.5, 0.8):
        _, fy = combined_forces(0.0, alpha, 3000.0, P, mu_scale=mu)
        _, fy_dry = combined_forces(0.0, alpha, 3000.0, P)
        assert np.abs(fy).max() == pytest.approx(mu * np.abs(fy_dry).max(), rel=1e-3)
        slope, slope_dry = (np.polyfit(alpha[:5], f[:5], 1)[0] for f in (fy, fy_dry))
        assert slope == pytest.approx(slope_dry, rel=0.01)  # the cornering stiffness does not change
        fx, _ = combined_forces(kappa, 0.0, 3000.0, P, mu_scale=mu)
        fx_dry, _ = combined_forces(kappa, 0.0, 3000.0, P)
        assert fx.max() == pytest.approx(mu * fx_dry.max(), rel=1e-3)
    fx_mix, _ = combined_forces(-0.3, 0.0, 3000.0, P, mu_scale=np.array([1.0, 0.5]))
    assert fx_mix[1] < fx_mix[0]  # broadcasts over mu_scale
    one, _ = combined_forces(KAPPA, ALPHA, FZ, P, gamma=GAMMA, mu_scale=1.0)
    np.testing.assert_array_equal(one, combined_forces(KAPPA, ALPHA, FZ, P, gamma=GAMMA)[0])


@pytest.mark.parametrize("vehicle", [1, 2, 3, 4])
def test_from_commonroad_reads_every_coefficient(vehicle):
    tire = setup_vehicle_parameters(vehicle_id=vehicle).tire
    params = TyreParams.from_commonroad(vehicle)
    for name, value in vars(params).items():
        assert isinstance(value, float) and value == getattr(tire, name)
    assert set(vars(params)) == set(vars(tire))


@pytest.mark.parametrize("vehicle", [0, 5, "2"])
def test_from_commonroad_rejects_unknown_vehicles(vehicle):
    with pytest.raises(ValueError, match="vehicle id"):
        TyreParams.from_commonroad(vehicle)


def test_the_folded_fast_path_equals_the_library_at_zero_camber():
    fast = MagicFormula(P)
    k, a, z = K[..., 0], A[..., 0], Z[..., 0]  # gamma = 0
    fx, fy = fast(k, a, z)
    np.testing.assert_allclose(fx, LIB_FX[..., 0], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(fy, LIB_FY[..., 0], rtol=1e-10, atol=1e-8)
    wet = MagicFormula(P, mu_scale=0.5)
    ref_x, ref_y = combined_forces(k, a, z, P, mu_scale=0.5)
    np.testing.assert_allclose(wet(k, a, z)[0], ref_x, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(wet(k, a, z)[1], ref_y, rtol=1e-10, atol=1e-8)
    assert np.all(np.array(fast(k, a, np.zeros_like(k))) == 0.0)  # an unloaded wheel pushes nothing


def test_a_mirrored_tyre_is_the_librarys_turned_round_and_its_peak_slip_is_the_curves():
    """``mirror = −1`` gives F_x(κ, −α) and −F_y(κ, −α) of the library's tyre (a left wheel's);
    ``peak_x`` is where the pure-slip F_x peaks, within p_vx1's small shift of it."""
    k, a, z = K[..., 0], A[..., 0], Z[..., 0]
    mirror = np.where(np.arange(k.shape[-1]) % 2 == 0, 1.0, -1.0)
    fx, fy = MagicFormula(P, mirror=mirror)(k, a, z)
    ref_x, ref_y = combined_forces(k, mirror * a, z, P)
    np.testing.assert_allclose(fx, ref_x, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(fy, mirror * ref_y, rtol=1e-10, atol=1e-8)
    assert np.abs(fy - MagicFormula(P)(k, a, z)[1]).max() > 1.0  # the asymmetric terms are there to mirror
    s = np.linspace(-0.5, 0.5, 200_001)
    for mu in (1.0, 0.1):
        peak = MagicFormula(P, mu).peak_x
        fx = longitudinal_pure(s, 0.0, 3000.0, P, mu)
        assert abs(P.p_hx1 - s[fx.argmax()]) == pytest.approx(peak, rel=0.06)  # measured 3.9–4.6% off: p_vx1
        assert P.p_hx1 - s[fx.argmin()] == pytest.approx(-peak, rel=0.06)
