"""LPV-DS (methods/lpvds): the P-QLF LMI on a fitted shape, its near miss, rollouts, contract."""

from __future__ import annotations

import numpy as np
import pytest

from lfdbench import Demonstration, FitFailed
from lfdbench.checks import check_method, synthetic_demos
from lfdbench.methods.lpvds import LPVDS
from lfdbench.methods.lpvds import estimator as estimator_module
from lfdbench.methods.lpvds.mixture import MixingWeights, dilate_covariances
from lfdbench.methods.lpvds.pqlf import energy_objective, learn_p, lmi_check
from lfdbench.metrics import grid_starts
from lfdbench.tasks.lasa import LASA


@pytest.fixture(scope="module")
def angle():
    return LASA(shape="Angle").load()


@pytest.fixture(scope="module")
def fitted(angle):
    return LPVDS().fit(angle.fit_sets()["main"])


def _lmi_max_eigs(A, P):
    return np.array([np.linalg.eigvalsh(a.T @ P + P @ a).max() for a in A])


def test_fitted_angle_satisfies_the_lmi(fitted):
    A, P = fitted.A_, fitted.P_
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0
    max_eigs = _lmi_max_eigs(A, P)
    assert np.all(max_eigs < 0)
    # the program's margin, up to the solver's residuals
    assert np.all(max_eigs <= -fitted.eps * (1 - 1e-3))
    cert = fitted.fit_info_["certificate"]
    assert cert["verified"] and cert["margin_met"]
    assert cert["max_eig_lmi"] == pytest.approx(max_eigs.max(), rel=1e-9)
    assert fitted.verify() == cert
    # P as learn_wsaqf leaves it: trace d^2, eigenvalues >= 0.1
    assert np.trace(P) == pytest.approx(4.0, rel=1e-6)
    assert np.linalg.eigvalsh(P).min() >= 0.1 - 1e-6


def test_v_decreases_along_the_field_everywhere_sampled(fitted, angle):
    """dV/dt = 2 (x - x*)^T P f(x) < 0 off the attractor: the LMI's consequence, sampled."""
    rng = np.random.default_rng(0)
    X = np.vstack([rng.uniform(-60, 20, size=(2000, 2)) * 1.5,
                   rng.normal(size=(200, 2)) * 1e4, rng.normal(size=(200, 2)) * 1e-2])
    vdot = 2.0 * np.einsum("ni,ij,nj->n", X, fitted.P_, fitted.predict(X))
    assert np.all(vdot < 0)
    assert np.allclose(fitted.predict(np.zeros((1, 2))), 0.0)
    assert np.all(fitted.lyapunov_function(X) > 0)


def test_angle_grid_starts_reach_the_goal(angle, fitted):
    first = angle.demos_[0]
    starts = grid_starts(first.x, 4)
    assert len(starts) == 16
    horizon = np.arange(int(30 * first.duration / first.dt) + 1) * first.dt
    grid = fitted.rollout(starts, horizon, goal_radius=1.0, bound=1e3 * angle.extent_)
    for start, traj in zip(starts, grid):
        assert traj.reached_goal, f"grid start {start} ended {traj.status} at {traj.x[-1]}"


def _near_miss(A, P, k, delta):
    """A copy of A with A_k moved so that eig_max(A_k^T P + P A_k) = delta exactly.

    With (lam, v) the top eigenpair of M = A_k^T P + P A_k, the change
    D = a P^-1 v v^T gives D^T P + P D = 2 a v v^T, so v stays an eigenvector with
    eigenvalue lam + 2a and the others are unchanged; a = (delta - lam) / 2.
    """
    A = np.array(A, copy=True)
    lam, vec = np.linalg.eigh(A[k].T @ P + P @ A[k])
    v = vec[:, -1]
    A[k] = A[k] + 0.5 * (delta - lam[-1]) * np.linalg.solve(P, np.outer(v, v))
    return A


def test_lmi_check_rejects_one_slightly_positive_eigenvalue(fitted):
    A, P = fitted.A_, fitted.P_
    bad = _near_miss(A, P, k=0, delta=1e-7)
    assert _lmi_max_eigs(bad, P)[0] == pytest.approx(1e-7, abs=1e-9)
    assert np.all(_lmi_max_eigs(bad, P)[1:] < 0)
    check = lmi_check(bad, P, fitted.eps)
    assert not check["verified"] and not check["margin_met"]
    assert check["max_eig_lmi"] > 0


def test_lmi_check_accepts_a_just_negative_one_but_flags_the_margin(fitted):
    A, P = fitted.A_, fitted.P_
    ok = lmi_check(_near_miss(A, P, k=0, delta=-1e-7), P, fitted.eps)
    assert ok["verified"] and not ok["margin_met"]  # stable, but short of eps = 1e-3
    at_margin = lmi_check(_near_miss(A, P, k=0, delta=-fitted.eps), P, fitted.eps)
    assert at_margin["verified"] and at_margin["margin_met"]


def test_lmi_check_rejects_an_indefinite_p(fitted):
    P_bad = np.diag([1.0, -1e-6])
    assert not lmi_check(fitted.A_, P_bad, fitted.eps)["verified"]


def test_fit_fails_when_the_check_fails(angle, monkeypatch):
    """A solver result that breaks the LMI is never returned as a model."""
    real = estimator_module._solve_program

    def perturbed(X, Xd, H, P, eps, solver):
        A, info = real(X, Xd, H, P, eps, solver)
        return _near_miss(A, P, k=1, delta=1e-6), info

    monkeypatch.setattr(estimator_module, "_solve_program", perturbed)
    model = LPVDS()
    with pytest.raises(FitFailed) as err:
        model.fit(angle.fit_sets()["main"])
    assert err.value.status == "lmi_violated"
    assert err.value.info["certificate"]["verified"] is False
    assert not model.is_fitted()


def test_identity_lyapunov_is_the_qlf_variant(angle):
    model = LPVDS(lyapunov="identity", max_components=4).fit(angle.fit_sets()["main"])
    assert np.array_equal(model.P_, np.eye(2))
    assert all(np.linalg.eigvalsh(a + a.T).max() <= -model.eps * (1 - 1e-3) for a in model.A_)


def test_learned_p_improves_the_energy_objective(angle):
    X = np.vstack([d.x for d in angle.fit_sets()["main"]])
    V = np.vstack([d.xdot for d in angle.fit_sets()["main"]])
    P, info = learn_p(X, V)
    assert energy_objective(P, X, V) <= energy_objective(np.eye(2), X, V)
    assert info["objective_final"] == pytest.approx(energy_objective(P, X, V))


def test_mixing_weights_sum_to_one_and_far_points_stay_finite():
    gamma = MixingWeights([0.3, 0.7], [[0.0, 0.0], [10.0, 0.0]], [np.eye(2), 2 * np.eye(2)])
    H = gamma(np.array([[1.0, 0.0], [1e6, -1e6], [5.0, 5.0]]))
    assert np.all(np.isfinite(H)) and np.allclose(H.sum(axis=1), 1.0)
    # the exact posterior at a point near both
    x = np.array([4.0, 1.0])
    dens = [0.3 * np.exp(-0.5 * x @ x) / (2 * np.pi),
            0.7 * np.exp(-0.25 * (x - [10, 0]) @ (x - [10, 0])) / (2 * np.pi * 2)]
    np.testing.assert_allclose(gamma(x[None])[0], np.array(dens) / sum(dens), rtol=1e-12)


def test_dilation_raises_thin_covariances_to_the_ratio():
    thin = np.array([np.diag([4.0, 0.04]), np.diag([1.0, 0.9])])
    out = dilate_covariances(thin, 0.25)
    # 0.04 / 4 = 0.01 < 0.25: the small eigenvalue grows by 4 (0.25 - 0.01) = 0.96
    np.testing.assert_allclose(out[0], np.diag([4.0, 1.0]))
    np.testing.assert_allclose(out[1], thin[1])  # already round enough


def test_direction_augmented_mixture_fits_and_is_stable(angle):
    model = LPVDS(direction_weight=20.0, max_components=6).fit(angle.fit_sets()["main"])
    assert model.fit_info_["certificate"]["verified"]
    assert model.means_.shape[1] == 2


def test_too_few_samples_is_one_clear_error():
    t = np.array([0.0, 1.0])
    demo = Demonstration(t, np.array([[1.0, 1.0], [0.0, 0.0]]), np.array([[-1.0, -1.0], [0, 0]]))
    with pytest.raises(Exception, match="at least 4 samples"):
        LPVDS(subsample=1).fit([demo])


def test_contract_checks_pass():
    results = check_method("lpvds")
    failed = [f"{r.name}: {r.message}" for r in results if not r.passed]
    assert not failed, failed


def test_fit_on_synthetic_demos_is_deterministic():
    a = LPVDS(seed=3).fit(synthetic_demos())
    b = LPVDS(seed=3).fit(synthetic_demos())
    np.testing.assert_array_equal(a.A_, b.A_)
    np.testing.assert_array_equal(a.P_, b.P_)


def _failing_solver(monkeypatch, failing):
    import cvxpy as cp

    real = cp.Problem.solve

    def solve(self, *args, solver=None, **kwargs):
        if solver in failing:
            raise cp.error.SolverError(f"toy failure of {solver}")
        return real(self, *args, solver=solver, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", solve)


def test_scs_takes_over_when_clarabel_fails(angle, monkeypatch):
    _failing_solver(monkeypatch, {"CLARABEL"})
    model = LPVDS(max_components=4).fit(angle.fit_sets()["main"])
    attempts = model.fit_info_["program"]["attempts"]
    assert [a["solver"] for a in attempts] == ["CLARABEL", "SCS"]
    assert attempts[0]["status"] == "solver_error" and "toy failure" in attempts[0]["error"]
    assert model.fit_info_["program"]["solver_used"] == "SCS"
    assert model.fit_info_["certificate"]["verified"]


def test_no_solver_is_a_clear_fit_failure(angle, monkeypatch):
    _failing_solver(monkeypatch, {"CLARABEL", "SCS"})
    with pytest.raises(FitFailed, match="not solved by CLARABEL or SCS") as err:
        LPVDS(max_components=4).fit(angle.fit_sets()["main"])
    assert err.value.status == "solver_failed"
