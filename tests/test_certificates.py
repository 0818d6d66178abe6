"""Safety checks (issue #20): for each, a near miss that must be rejected and a model that must
be accepted, with the numbers derived by hand.

- CVF-P: ``verified`` needs the SOS certificate (certified rate >= (1 - 1e-3) tau, the rate
  being ``tau + min(lambda_min lower bound, 0) / lambda_min(M)``) AND the sampled eigenvalue
  check (``lambda_max(sym(M J) + tau M) <= 1e-3 tau`` along the fitted paths);
- SEDS: the post-fit check (``eig(A_k + A_k^T) < 0`` for every k) and the SLSQP constraint
  (``-eig(A_k + A_k^T) - margin >= 0``, every eigenvalue of every component);
- CLF-DM: the fitted model is accepted only if V > 0 and grad V . predict < 0 on the check box,
  and the online correction gives grad V . predict = -rho wherever it acts.
"""

from __future__ import annotations

import numpy as np
import pytest
from _polyfield_imports import (CVFP, RATE_TOLERANCE, PolynomialField, contraction_certificate,
                                contraction_matrices, path_degree_bound)
from scipy.integrate import solve_ivp

from lfdbench import Demonstration
from lfdbench.errors import FitFailed
from lfdbench.methods.gmr import seds as seds_module
from lfdbench.methods.gmr.clfdm import CLFDM, _WSAQF
from lfdbench.methods.gmr.mixture import StackedGMR
from lfdbench.methods.gmr.seds import SEDS

# -- CVF-P -----------------------------------------------------------------------------------
TAU = 1.0
#: a constant metric with lambda_min(M) = 0.25 (the rate must be divided by it)
METRIC = np.diag([1.0, 0.25])


def _decay_demos(rate=2.0, n=3):
    t = np.linspace(0.0, 3.0, 121)
    demos = []
    for k in range(n):
        ang = 0.3 + 2.0 * np.pi * k / n
        x0 = 20.0 * np.array([np.cos(ang), np.sin(ang)])
        x = np.exp(-rate * t)[:, None] * x0[None]
        demos.append(Demonstration(t, x, -rate * x, name=f"d{k}"))
    return demos


@pytest.fixture(scope="module")
def cvfp_metric():
    """A degree-1 CVF-P with M = diag(1, 0.25), tau = 1, fitted to x' = -2 x (rate 2 in any
    metric: certifiable)."""
    demos = _decay_demos()
    model = CVFP(degree=1, tau=TAU, metric=METRIC.tolist(), path_degree=1).fit(demos)
    return model, demos


def _linear_field(A):
    """f(x) = A x as a PolynomialField: z(x) = (x1, x2), f = C^T z, so C = A^T."""
    return PolynomialField(np.eye(2, dtype=int), np.asarray(A, float).T, 1.0)


def _exact_grams(model, A):
    """Gram matrices that are exactly the constraint matrix P = -sym(M A) - tau M (constant in
    t for a linear field: the SOS form has degree 0, one block, Q = P), one per path piece."""
    field = _linear_field(A)
    assert path_degree_bound(field.degree, 1) == 0
    P = -contraction_matrices(np.asarray(A, float)[None], METRIC, TAU)[0]
    n_pieces = sum(p.n_pieces for p in model.paths_)
    return field, [[P.copy()] for _ in range(n_pieces)]


def test_cvfp_fitted_model_is_verified(cvfp_metric):
    model, demos = cvfp_metric
    cert = model.fit_info_["certificate"]
    assert cert["verified"] is True
    assert cert["metric_min_eig"] == pytest.approx(0.25)
    assert cert["certified_rate"] >= (1 - RATE_TOLERANCE) * TAU


def test_certified_rate_is_divided_by_lambda_min_of_M(cvfp_metric):
    """A = diag(-1, -0.5), M = diag(1, 0.25), tau = 1:
    P = -sym(M A) - tau M = diag(1 (1 - 1), 0.25 (0.5 - 1)) = diag(0, -0.125); with Q = P the
    SOS bound is lambda_min(P) = -0.125 exactly (no residual), so the certified rate is
    tau + (-0.125) / lambda_min(M) = 1 - 0.125 / 0.25 = 0.5: the true rate of x2' = -0.5 x2.
    (Without the division it would be 0.875.)"""
    model, demos = cvfp_metric
    A = np.diag([-1.0, -0.5])
    field, grams = _exact_grams(model, A)
    cert = model.certify(demos, field=field, grams=grams)
    assert max(cert["sos"]["lambda_min_lower_bound"]) == pytest.approx(-0.125, abs=1e-12)
    assert cert["certified_rate"] == pytest.approx(0.5, abs=1e-9)
    # the sampled check: lambda_max(sym(M A) + tau M) = max(0, 0.25 * 0.5) = 0.125
    assert cert["max_eig_path"] == pytest.approx(0.125, abs=1e-12)
    assert cert["verified"] is False


def test_a_rate_just_short_of_tau_after_the_metric_division_is_rejected(cvfp_metric):
    """A = diag(-1, -0.998): P = diag(0, 0.25 (0.998 - 1)) = diag(0, -5e-4). Certified rate
    1 - 5e-4 / 0.25 = 0.998 < (1 - 1e-3) tau: rejected (undivided it would pass at 0.9995).
    The sampled check alone passes: lambda_max = 0.25 * 0.002 = 5e-4 <= 1e-3 tau."""
    model, demos = cvfp_metric
    field, grams = _exact_grams(model, np.diag([-1.0, -0.998]))
    cert = model.certify(demos, field=field, grams=grams)
    assert cert["certified_rate"] == pytest.approx(0.998, abs=1e-9)
    assert cert["max_eig_path"] == pytest.approx(5e-4, abs=1e-12)
    assert cert["max_eig_path"] <= RATE_TOLERANCE * TAU
    assert cert["verified"] is False


def test_an_exact_certificate_at_rate_tau_is_accepted(cvfp_metric):
    """A = -I, tau = 1: P = -sym(-M) - M = 0, Q = 0: certified rate exactly 1, max eig 0."""
    model, demos = cvfp_metric
    field, grams = _exact_grams(model, -np.eye(2))
    cert = model.certify(demos, field=field, grams=grams)
    assert cert["certified_rate"] == pytest.approx(1.0, abs=1e-12)
    assert cert["max_eig_path"] == pytest.approx(0.0, abs=1e-12)
    assert cert["verified"] is True


def test_gram_matrices_off_by_a_little_are_rejected(cvfp_metric):
    """The same exact field (A = -I, P = 0) with Gram matrices Q = 1e-4 diag(1, -1): identity
    residual 1e-4 and lambda_min(Q) = -1e-4, bound -2e-4, rate 1 - 2e-4 / 0.25 = 0.9992 passes;
    Q = 1e-3 diag(1, -1): bound -2e-3, rate 1 - 0.008 = 0.992 < 0.999, rejected."""
    model, demos = cvfp_metric
    field, grams = _exact_grams(model, -np.eye(2))
    for eps, rate, ok in ((1e-4, 0.9992, True), (1e-3, 0.992, False)):
        bad = [[piece[0] + eps * np.diag([1.0, -1.0])] for piece in grams]
        cert = model.certify(demos, field=field, grams=bad)
        assert cert["certified_rate"] == pytest.approx(rate, abs=1e-9)
        assert cert["verified"] is ok


def test_verified_needs_the_sampled_eigenvalue_check(cvfp_metric):
    """A certificate that claims the full rate (SOS lower bound 0) for a field that is not
    contracting at tau along the paths: A = -(1 - 0.004) I gives lambda_max(sym(M A) + tau M)
    = 0.004 * lambda_max(M) = 4e-3 > 1e-3 tau. Only the sampled check can reject it."""
    model, demos = cvfp_metric
    claims_full_rate = {"lambda_min_lower_bound": [0.0]}
    near_miss = contraction_certificate(
        _linear_field(-(1 - 0.004) * np.eye(2)), model.paths_, demos, METRIC, TAU,
        required=True, sos_check=claims_full_rate)
    assert near_miss["certified_rate"] == pytest.approx(TAU)
    assert near_miss["max_eig_path"] == pytest.approx(4e-3, abs=1e-12)
    assert near_miss["verified"] is False
    ok = contraction_certificate(_linear_field(-np.eye(2)), model.paths_, demos, METRIC, TAU,
                                 required=True, sos_check=claims_full_rate)
    assert ok["max_eig_path"] == pytest.approx(0.0, abs=1e-12) and ok["verified"] is True
    # and without any SOS certificate, nothing is verified
    none = contraction_certificate(_linear_field(-np.eye(2)), model.paths_, demos, METRIC, TAU,
                                   required=True, sos_check=None)
    assert none["verified"] is False


# -- SEDS ------------------------------------------------------------------------------------
def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _a_with_sym_eigenvalues(lam, theta=np.pi / 4, w=0.7):
    """A with A + A^T = R diag(lam) R^T (rotated: diagonal entries all negative for lam =
    (-2, 1e-3)) plus an antisymmetric part w J (A itself is Hurwitz: trace < 0, det > 0)."""
    R = _rot(theta)
    S = R @ np.diag(lam) @ R.T
    return 0.5 * S + w * np.array([[0.0, 1.0], [-1.0, 0.0]])


def _seds_with(As):
    """A SEDS model holding the given A_k and valid covariances (Sigma_x = 100 I, conditional
    covariance I), as ``_store_model`` lays them out."""
    model = SEDS(n_components=len(As))
    d = 2
    A = np.array(As, float)
    sig_x = np.repeat(100.0 * np.eye(d)[None], len(A), axis=0)
    cov = np.empty((len(A), 2 * d, 2 * d))
    cov[:, :d, :d] = sig_x
    cov[:, d:, :d] = A @ sig_x
    cov[:, :d, d:] = cov[:, d:, :d].transpose(0, 2, 1)
    cov[:, d:, d:] = np.eye(d) + A @ sig_x @ A.transpose(0, 2, 1)
    model.A_, model.covariances_ = A, cov
    return model, seds_module._Layout(len(A), d, "mse", "parametrization")


def test_seds_post_fit_check_rejects_one_slightly_positive_eigenvalue():
    near_miss = _a_with_sym_eigenvalues([-2.0, 1e-3])
    assert np.all(np.diag(near_miss) < 0) and np.all(np.linalg.eigvals(near_miss).real < 0)
    good = _a_with_sym_eigenvalues([-2.0, -1e-3])
    for As, ok in (([good, good], True), ([near_miss], False), ([good, near_miss], False)):
        model, layout = _seds_with(As)
        check = model._verify(layout, 0.05, 1.0, 1.0)
        assert check["satisfied"] is ok, As
        expected = max(np.linalg.eigvalsh(a + a.T).max() for a in As)
        assert check["max_eig_sym_A"] == pytest.approx(expected, abs=1e-12)
    model, layout = _seds_with([good, near_miss])
    assert model._verify(layout, 0.05, 1.0, 1.0)["max_eig_sym_A"] == pytest.approx(1e-3)


def test_seds_slsqp_constraint_is_every_eigenvalue_below_minus_margin():
    K, d, margin = 2, 2, 0.05
    layout = seds_module._Layout(K, d, "mse", "constraints")
    theta = np.zeros(layout.size)

    def constraints(As):
        theta[layout.slices["A"]] = np.array(As).ravel()
        return seds_module._stability_constraints(theta, layout, margin)[0]

    # eig(A_k + A_k^T) = (-2, -0.06) and (-0.5, -0.07): c = -eig - margin = (1.95, 0.01), ...
    good = [_a_with_sym_eigenvalues([-2.0, -0.06]), _a_with_sym_eigenvalues([-0.5, -0.07], 0.3)]
    c = constraints(good)
    assert c.shape == (K * d,)
    np.testing.assert_allclose(np.sort(c), np.sort([1.95, 0.01, 0.45, 0.02]), atol=1e-12)
    assert np.all(c >= 0)
    # one eigenvalue slightly positive (second component): that constraint is violated
    near_miss = [good[0], _a_with_sym_eigenvalues([-0.5, 1e-3], 0.3)]
    c = constraints(near_miss)
    assert c.min() == pytest.approx(-1e-3 - margin, abs=1e-12)
    # inside (-margin, 0): stable, yet short of the margin, still infeasible
    c = constraints([good[0], _a_with_sym_eigenvalues([-0.5, -0.04], 0.3)])
    assert c.min() == pytest.approx(0.04 - margin, abs=1e-12) and c.min() < 0


def _shear_demos():
    """x' = A x with A = [[-1, 4], [0, -1]]: Hurwitz, but A + A^T has eigenvalues 2 and -6, so
    the unconstrained fit would break the SEDS condition."""
    A = np.array([[-1.0, 4.0], [0.0, -1.0]])
    t = np.linspace(0.0, 6.0, 151)
    demos = []
    for k, x0 in enumerate(([30.0, 10.0], [-20.0, 25.0], [10.0, -30.0])):
        sol = solve_ivp(lambda _t, x: A @ x, (0, 6.0), x0, t_eval=t, rtol=1e-10, atol=1e-10)
        demos.append(Demonstration(t, sol.y.T, sol.y.T @ A.T, name=f"s{k}"))
    return demos


def test_seds_slsqp_fit_meets_the_margin_on_data_that_pull_against_it():
    model = SEDS(n_components=1, stability="constraints", subsample=2, max_iter=300, seed=0)
    model.fit(_shear_demos())
    info = model.fit_info_
    assert info["optimizer"]["method"] == "SLSQP"
    check = info["constraints"]
    assert check["satisfied"] and check["margin_met"]
    scale_x, scale_v = info["scale_x"], info["scale_v"]
    required = -0.05 * scale_v / scale_x  # the margin in physical units (1/s)
    for a in model.A_:
        assert np.linalg.eigvalsh(a + a.T).max() <= required * (1 - 1e-6)


# -- CLF-DM ----------------------------------------------------------------------------------
def _linear(B) -> StackedGMR:
    """The GMR base field x' = B x exactly: one component (responsibility 1), no offset."""
    return StackedGMR.from_linear(np.ones(1), np.zeros((1, 2)), np.asarray(B, float)[None],
                                  covariances_x=np.eye(2)[None])


ROTATION = np.array([[0.0, -1.0], [1.0, 0.0]])
X_CHECK = np.array([[-30.0, -20.0], [30.0, 25.0], [5.0, -10.0]])  # _verify boxes around these


def _clfdm(P0, base, rho0=1.0):
    model = CLFDM(rho0=rho0)
    model.gmr_ = _linear(base)
    model.energy_ = _WSAQF(np.array([1.0]), np.zeros((0, 2)), np.array([P0], float), 1.0)
    model.energy_scale_ = 1.0
    return model


def test_clfdm_accepts_a_quadratic_clf_with_its_correction():
    """V = |x|^2 and a rotation base field (grad V . f = 0): the correction must give
    grad V . predict = -rho = -rho0 (1 - exp(-kappa0 |x|^2)) |grad V| < 0."""
    model = _clfdm(np.eye(2), ROTATION)
    check = model._verify(X_CHECK)
    assert check["passed"] is True
    assert check["min_V_over_norm2"] == pytest.approx(1.0)
    X = np.random.default_rng(0).uniform(-50, 50, size=(500, 2))
    g = 2.0 * X  # grad |x|^2
    rho = 1.0 * (1.0 - np.exp(-0.1 * np.sum(X * X, axis=1))) * np.linalg.norm(g, axis=1)
    vdot = np.sum(g * model.predict(X), axis=1)
    np.testing.assert_allclose(vdot, -rho, rtol=1e-9, atol=1e-9)


def test_clfdm_correction_turns_an_expanding_field_around():
    """Base field x' = x (V rises at 2 |x|^2): predict = x - (2|x|^2 + rho) / |2x|^2 2x, so
    grad V . predict = -rho exactly."""
    model = _clfdm(np.eye(2), np.eye(2))
    X = np.random.default_rng(1).uniform(-50, 50, size=(500, 2))
    g = 2.0 * X
    rho = (1.0 - np.exp(-0.1 * np.sum(X * X, axis=1))) * np.linalg.norm(g, axis=1)
    expected = X - ((np.sum(g * X, axis=1) + rho) / np.sum(g * g, axis=1))[:, None] * g
    np.testing.assert_allclose(model.predict(X), expected, rtol=1e-12, atol=1e-12)
    assert model._verify(X_CHECK)["passed"] is True


def test_clfdm_rejects_a_lyapunov_function_that_is_not_positive_definite():
    """P0 = diag(1, -1e-3): V(0, x2) = -1e-3 x2^2 < 0."""
    model = _clfdm(np.diag([1.0, -1e-3]), ROTATION)
    check = model._verify(X_CHECK)
    assert check["min_V_over_norm2"] == pytest.approx(-1e-3, rel=1e-6)
    assert check["passed"] is False


def test_clfdm_rejects_a_field_that_only_conserves_V():
    """rho0 = 0 and a rotation: grad V . predict = 0 (V constant), not a decrease."""
    model = _clfdm(np.eye(2), ROTATION, rho0=0.0)
    check = model._verify(X_CHECK)
    assert check["max_vdot"] == pytest.approx(0.0, abs=1e-9)
    assert check["passed"] is False and check["vdot_violations"] > 0


def test_clfdm_fit_fails_when_the_check_fails(monkeypatch):
    from lfdbench.checks import synthetic_demos

    monkeypatch.setattr(CLFDM, "_verify", lambda self, X: {"passed": False, "vdot_violations": 3})
    with pytest.raises(FitFailed) as err:
        CLFDM(n_components=3).fit(synthetic_demos())
    assert err.value.status == "certificate_violated"
