"""The PSF fit's numerical core (giirs.track_model) against its definitions, built densely.

The shortcuts of the hot loop (the background offsets eliminated by the per-frame pixel mean,
J^T J and J^T r without forming the Jacobian, the products of a Gaussian from its 1-D factors,
the x and y profiles in one pass) are checked against a reference written from the model's
definition: the full centred design with one amplitude and one offset column per frame, its
least-squares solution by numpy, and Kaufman's Jacobian as the finite-difference derivative of
the model at fixed linear parameters projected off the design's span.
"""

import dataclasses

import numpy as np
import pytest

from giirs.fit import PsfFitConfig
from giirs.geometry import pixel_edges
from giirs.psf import profile_and_derivative, profile_derivatives, render_spot, track_profiles
from giirs.track_model import TrackModel

N_FRAMES, SHAPE, SIGMA_N = 14, (12, 5), 3.0
TT = np.arange(N_FRAMES) / 3.0 - (N_FRAMES - 1) / 6.0
VX = 1.4


def _region(seed=0, offsets=True):
    """Frames of a spot moving along x, a fixed pattern, frame offsets and noise."""
    rng = np.random.default_rng(seed)
    cube = np.zeros((N_FRAMES,) + SHAPE) + 200.0 + 5.0 * rng.standard_normal(SHAPE)
    for i, t in enumerate(TT):
        render_spot(cube[i], 5.6 + VX * t, 2.3, 2000.0 * (1 + 0.1 * np.sin(i)), 0.32,
                    smear_x=VX / 3)
    if offsets:
        cube += 20.0 * np.sin(np.arange(N_FRAMES))[:, None, None]
    return cube + SIGMA_N * rng.standard_normal(cube.shape)


def _model(config, pixels=None, seed=0):
    region = _region(seed)
    pixels = np.ones(SHAPE, bool) if pixels is None else pixels
    model = TrackModel(region, pixels, 0, 0, TT, config, SIGMA_N)
    model.select(np.ones(N_FRAMES, bool))
    return model, region, pixels


def _params(model):
    p = model.initial([5.63, VX * 1.02, 2.27, 0.01])
    if model.n_psf and not model.halo:
        p[4:] += 0.05  # off the configured widths, so that their derivatives are not at rest
    return p


def _reference(model, region, pixels, p, step=1e-6):
    """Residuals, linear parameters and Kaufman's Jacobian from the dense centred design."""
    w = pixels.ravel().astype(float)
    n, k = N_FRAMES, w.size
    centre = np.eye(n) - 1.0 / n

    config, smear = model.config, p[1] * model.config.exposure

    def design(q):
        blocks = np.zeros((n, k, 2 * n))
        # the model itself, weighted by the pixels, with the smear held (the fit's Jacobian
        # leaves out the smear's own dependence on vx)
        model.config = dataclasses.replace(config, exposure=smear / q[1])
        p_model = model.profiles(q)[0]
        model.config = config
        for i in range(n):
            blocks[i, :, i] = p_model[i]
            blocks[i, :, n + i] = w
        cols = blocks if model.background else blocks[:, :, :n]
        return np.einsum("ij,jkc->ikc", centre, cols).reshape(n * k, -1)

    data = np.einsum("ij,jk->ik", centre, region.reshape(n, -1) * w).ravel()
    xc = design(p)
    u = np.linalg.lstsq(xc, data, rcond=None)[0]  # minimum norm: the offsets sum to zero
    r = (data - xc @ u) / SIGMA_N
    # d(X_c u)/dp at fixed u, centrally differenced, projected off the span of X_c
    d = np.stack([(design(p + step * e) @ u - design(p - step * e) @ u) / (2 * step)
                  for e in np.eye(p.size)], axis=1)
    jac = -(d - xc @ np.linalg.lstsq(xc, d, rcond=None)[0]) / SIGMA_N
    return r, u, jac


CASES = [("fixed", False), ("fixed", True), ("estimate", False), ("estimate", True),
         ("estimate_xy", True), ("core_halo", True)]


@pytest.mark.parametrize("saturated", [False, True])
@pytest.mark.parametrize(("mode", "background"), CASES)
def test_residuals_and_jacobian_match_the_dense_design(mode, background, saturated):
    pixels = np.ones(SHAPE, bool)
    if saturated:
        pixels[5:7, 2] = False  # left out, as saturated pixels are
    model, region, pixels = _model(PsfFitConfig(psf_mode=mode, fit_background=background,
                                                exposure=1 / 3), pixels)
    p = _params(model)
    r_ref, u_ref, jac_ref = _reference(model, region, pixels, p)
    r, _, _, _, u = model.residual_matrix(p)
    scale = np.abs(r_ref).max()
    np.testing.assert_allclose(r.ravel(), r_ref, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-9 * np.abs(u_ref).max())
    jac = model.jacobian(p)
    np.testing.assert_allclose(jac, jac_ref, rtol=0, atol=2e-6 * np.abs(jac_ref).max())
    # the normal equations are those of that Jacobian, without forming it
    normal, grad = model.normal_equations(p)
    np.testing.assert_allclose(normal, jac.T @ jac, rtol=1e-10, atol=1e-10 * np.abs(normal).max())
    np.testing.assert_allclose(grad, jac.T @ model.residuals(p), rtol=1e-8,
                               atol=1e-10 * np.abs(grad).max())


def test_normal_equations_carry_the_width_prior():
    config = PsfFitConfig(psf_mode="estimate_xy", sigma_prior_px=0.05, exposure=1 / 3,
                          fit_background=True)
    model, _, _ = _model(config)
    p = _params(model)
    jac, r = model.jacobian(p), model.residuals(p)
    assert jac.shape[0] == r.size == N_FRAMES * SHAPE[0] * SHAPE[1] + 2
    normal, grad = model.normal_equations(p)
    np.testing.assert_allclose(normal, jac.T @ jac, rtol=1e-10)
    np.testing.assert_allclose(grad, jac.T @ r, rtol=1e-8, atol=1e-10 * np.abs(grad).max())


def test_a_variant_shares_the_data_and_reselects_for_another_background():
    config = PsfFitConfig(psf_mode="estimate", fit_background=True, exposure=1 / 3)
    model, region, pixels = _model(config)
    for other in (PsfFitConfig(psf_mode="fixed", fit_background=True, exposure=1 / 3),
                  PsfFitConfig(psf_mode="fixed", fit_background=False, exposure=1 / 3)):
        fresh = TrackModel(region, pixels, 0, 0, TT, other, SIGMA_N)
        fresh.select(np.ones(N_FRAMES, bool))
        p = fresh.initial([5.63, VX, 2.27, 0.0])
        np.testing.assert_array_equal(model.variant(other).residuals(p), fresh.residuals(p))


@pytest.mark.parametrize("smear", [0.0, 0.47])
def test_track_profiles_are_the_one_dimensional_profiles(smear):
    xc = np.array([[3.1], [3.72], [4.4]])
    yc = np.array([[1.9], [2.05], [2.3]])
    bx, by = pixel_edges(0, 8), pixel_edges(0, 5)
    got = track_profiles(xc, smear, bx, 0.31, yc, by, 0.27)
    want = (*profile_derivatives(xc, smear, bx, 0.31), *profile_derivatives(yc, 0.0, by, 0.27))
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
    held = track_profiles(xc, smear, bx, 0.31, yc, by, 0.27, widths=False)
    want = (*profile_and_derivative(xc, smear, bx, 0.31),
            *profile_and_derivative(yc, 0.0, by, 0.27))
    assert held[2] is None and held[5] is None
    for a, b in zip(held[:2] + held[3:5], want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)


def test_a_trial_budget_stops_the_steps_and_its_continuation_reaches_the_same_minimum():
    # giirs.fit tries a core + halo on a budget (HALO_TRIAL_EVALUATIONS) and continues it only
    # when it already pays: stopped early, the trial hands back its last point with no
    # Levenberg-Marquardt after it, and the steps from there end where those from the start do.
    from giirs.track_solver import MAX_HALVINGS, gauss_newton

    config = PsfFitConfig(psf_mode="core_halo", sigma_psf=0.32, exposure=1 / 3)
    model, _, _ = _model(config)
    start = _params(model)
    full = gauss_newton(model, start.copy(), config)
    assert full[5] and full[4] > 3  # converged, in more evaluations than the trial's budget
    p, p_eval, normal, cov, nfev, success, message = gauss_newton(model, start.copy(), config,
                                                                  budget=3)
    assert not success and normal is None and cov is None and p_eval is p
    assert 3 <= nfev <= 3 + MAX_HALVINGS and "Levenberg" not in message
    rest = gauss_newton(model, p, config)
    assert rest[5]
    # both stop within the solver's tolerance of the minimum, a small part of a standard error
    apart = np.abs(rest[0] - full[0]) / np.sqrt(np.diag(full[3]))
    assert np.all(apart < 0.1), apart
