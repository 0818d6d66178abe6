"""CLF-DM plugin (methods/gmr/clfdm.py): learned CLF, correction, convergence on Angle, contract."""

import json

import numpy as np
import pytest
from scipy.optimize import approx_fprime

import lfdbench
from lfdbench import ConfigError, Demonstration, InvalidDemonstrationError, registry
from lfdbench.checks import check_method, synthetic_demos
from lfdbench.configs import config_node
from lfdbench.methods.gmr import CLFDM
from lfdbench.methods.gmr.clfdm import _EnergyProblem
from lfdbench.methods.gmr.mixture import StackedGMR
from lfdbench.metrics import grid_starts
from lfdbench.tasks.lasa import LASA


@pytest.fixture(scope="module")
def angle():
    return LASA(shape="Angle").load()


@pytest.fixture(scope="module")
def fitted(angle):
    return CLFDM().fit(angle.fit_sets()["main"])


@pytest.fixture(scope="module")
def small():
    """A quick model on the harness's synthetic spirals (600 samples, K = 3)."""
    return CLFDM(n_components=3).fit(synthetic_demos())


def _assert_v_decreases(model, traj):
    V = model.lyapunov(traj.x)
    rises = np.diff(V)
    # the field guarantees dV/dt <= -rho < 0; allow only round-off of the integrator
    assert rises.max() <= 1e-9 * V[0], (
        f"V rose by {rises.max():.3g} (V0 = {V[0]:.3g}) at t = {traj.t[1 + np.argmax(rises)]:.3f}")


def test_angle_v_decreases_and_every_start_reaches_goal(angle, fitted):
    first = angle.demos_[0]
    starts = grid_starts(first.x, 4)
    np.testing.assert_allclose(starts[0], np.floor(first.x.min(axis=0)))
    np.testing.assert_allclose(starts[-1], np.ceil(first.x.max(axis=0)))
    horizon = np.arange(int(30 * first.duration / first.dt) + 1) * first.dt
    bound = 1e3 * angle.extent_
    grid = fitted.rollout(starts, horizon, goal_radius=1.0, bound=bound)
    assert len(grid) == 16
    for start, traj in zip(starts, grid):
        assert traj.reached_goal, f"grid start {start} ended {traj.status} at {traj.x[-1]}"
        assert np.linalg.norm(traj.x[-1]) <= 1.0
        _assert_v_decreases(fitted, traj)
    for d in angle.demos_:
        t_long = np.arange(int(30 * d.duration / d.dt) + 1) * d.dt
        (traj,) = fitted.rollout(d.x[:1], t_long, goal_radius=1.0, bound=bound)
        assert traj.reached_goal, f"{d.name} ended {traj.status} at {traj.x[-1]}"
        _assert_v_decreases(fitted, traj)


def test_fit_info_records_optimiser_constraints_and_certificate(fitted):
    info = fitted.fit_info_
    clf = info["clf"]
    assert "L-BFGS-B" in clf["optimizer"] and clf["n_iter"] > 0
    assert clf["objective_final"] < clf["objective_initial"]
    assert clf["constraint_margin_eigenvalue"] >= -1e-12
    np.testing.assert_allclose(clf["trace_per_P"], 1.0)
    assert clf["constraint_margin_prior"] > 0
    # the learned CLF agrees with (nearly) every demonstrated velocity on Angle
    assert clf["fraction_demo_velocities_descending"] > 0.95
    check = info["verification"]
    assert check["passed"] and check["vdot_violations"] == 0
    assert check["min_V_over_norm2"] > 0 and check["max_vdot"] < 0
    assert check["max_vdot_plus_rho"] <= 1e-9
    assert json.loads(json.dumps(info)) == info  # JSON-serialisable for the run record


@pytest.mark.parametrize("rho_form", ["code", "paper"])
def test_correction_enforces_the_decrease_rate(small, rho_form):
    model = CLFDM(**{**small.get_params(), "rho_form": rho_form}).fit(synthetic_demos())
    X = np.random.default_rng(0).uniform(-80, 80, size=(2000, 2))
    g = model.energy_.grad(X)
    vdot = np.sum(g * model.predict(X), axis=1)
    rho = model._rho(X, np.sum(g * g, axis=1))
    assert np.all(rho > 0)
    assert np.all(vdot <= -rho + 1e-9 * np.abs(vdot).max())
    # no correction where the base field already descends fast enough
    F = model.base_field(X)
    calm = np.sum(g * F, axis=1) + rho < 0
    assert calm.any()
    np.testing.assert_array_equal(model._numpy_predict(X)[calm], F[calm])
    # the compiled field: the same GMR velocity, summed in another order than numpy's
    np.testing.assert_allclose(model.predict(X)[calm], F[calm], rtol=1e-12,
                               atol=1e-12 * np.abs(F).max())


def test_lyapunov_function_is_positive_definite_with_matching_gradient(small):
    assert small.lyapunov(np.zeros((1, 2)))[0] == 0.0
    X = np.random.default_rng(1).normal(scale=40, size=(500, 2))
    V = small.lyapunov(X)
    assert np.all(V > 0)
    eps = 1e-5
    numeric = np.stack([(small.lyapunov(X + eps * e) - small.lyapunov(X - eps * e)) / (2 * eps)
                        for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(small.lyapunov_grad(X), numeric, rtol=1e-5,
                               atol=1e-7 * np.abs(numeric).max())


@pytest.mark.parametrize("n_asym", [0, 1, 2])
@pytest.mark.parametrize("priors,trace_one", [(True, True), (True, False), (False, True),
                                              (False, False)])
def test_objective_gradient_matches_finite_differences(n_asym, priors, trace_one):
    rng = np.random.default_rng(n_asym)
    Z = rng.normal(size=(300, 2))
    U = -Z + 0.5 * rng.normal(size=Z.shape)
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    problem = _EnergyProblem(Z, U, n_asym, 1e-4, 0.1, priors, trace_one)
    theta = problem.initial_guess(rng, random=True)
    J, grad = problem.objective(theta)
    numeric = approx_fprime(theta, lambda th: problem.objective(th)[0], 1e-7)
    np.testing.assert_allclose(grad, numeric, atol=1e-5 * max(1.0, np.abs(numeric).max()))
    priors_, mus, mats = problem.unpack(theta)
    assert np.isclose(priors_.sum(), 1.0) and mus.shape == (n_asym, 2)
    assert np.all(np.linalg.eigvalsh(mats) >= 0.1 - 1e-12)
    if trace_one:
        np.testing.assert_allclose(np.trace(mats, axis1=1, axis2=2), 1.0)


def reference_gmr(X, weights, means, covariances, n):
    """E[x' | x] of a joint GMM, component by component, straight from the formulas."""
    from scipy.stats import multivariate_normal

    dens = np.stack([w * multivariate_normal(m[:n], c[:n, :n]).pdf(X)
                     for w, m, c in zip(weights, means, covariances)], axis=1)
    h = dens / dens.sum(axis=1, keepdims=True)
    cond = np.stack([m[n:] + (X - m[:n]) @ np.linalg.solve(c[:n, :n], c[:n, n:])
                     for m, c in zip(means, covariances)], axis=1)  # (N, K, n)
    return np.einsum("nk,nki->ni", h, cond)


def test_gmr_matches_a_plain_reference(small):
    rng = np.random.default_rng(2)
    X = rng.normal(scale=40, size=(50, 2))
    from sklearn.mixture import GaussianMixture

    D = np.hstack([X, X @ rng.normal(size=(2, 2)) + rng.normal(size=X.shape)])
    gm = GaussianMixture(3, random_state=0).fit(D)
    Q = rng.normal(scale=60, size=(40, 2))
    np.testing.assert_allclose(StackedGMR(gm.weights_, gm.means_, gm.covariances_, 2)(Q),
                               reference_gmr(Q, gm.weights_, gm.means_, gm.covariances_, 2),
                               rtol=1e-10, atol=1e-10)


def test_contract_checks_pass():
    results = check_method("clfdm")
    failed = [f"{r.name}: {r.message}" for r in results if not r.passed]
    assert not failed, failed


def test_contract_by_hand(small, tmp_path):
    params = dict(n_components=3, n_asymmetric=2, rho_form="paper", seed=4)
    model = CLFDM(**params)
    assert vars(model) == {**CLFDM().get_params(), **params}  # stores parameters only
    assert model.fit(synthetic_demos()) is model
    X = np.random.default_rng(3).normal(scale=30, size=(25, 2))
    V = small.predict(X)
    assert V.shape == X.shape and np.all(np.isfinite(V))
    np.testing.assert_allclose(np.vstack([small.predict(X[i:i + 1]) for i in range(len(X))]), V,
                               rtol=1e-12, atol=1e-12)
    path = small.save(tmp_path / "clfdm.pkl")
    loaded = lfdbench.load_model(path)
    assert type(loaded) is CLFDM and loaded.get_params() == small.get_params()
    np.testing.assert_array_equal(loaded.predict(X), V)
    with pytest.raises(ValueError, match="shape"):
        small.predict(np.zeros((3, 3)))


def test_generated_config_lists_every_parameter_with_its_default():
    cfg = config_node("method", CLFDM)
    assert cfg.pop("name") == "clfdm"
    assert cfg == CLFDM().get_params()
    assert registry.make("method", "clfdm", cfg).get_params() == CLFDM().get_params()
    choices = CLFDM().choices()
    assert choices["rho_form"] == "code" and "rho_default_reason" in choices


def test_too_few_samples_for_k_is_one_clear_error():
    t = np.linspace(0, 1, 12)
    x = np.outer(1 - t, [10.0, 5.0])
    demo = Demonstration(t, x, np.gradient(x, t, axis=0), "tiny")
    with pytest.raises(InvalidDemonstrationError, match=r"12 samples.*K=10.*50"):
        CLFDM(n_components=10).fit([demo])


@pytest.mark.parametrize("bad", [dict(rho_form="exact"), dict(n_components=0),
                                 dict(tol_mat_bias=0.6), dict(subsample=1.5), dict(rho0=-1.0)])
def test_bad_parameters_raise_config_error(bad):
    with pytest.raises(ConfigError, match=next(iter(bad))):
        CLFDM(**bad).fit(synthetic_demos())


@pytest.mark.parametrize("rho_form", ["code", "paper"])
def test_jacobian_matches_central_differences(fitted, rho_form):
    """CLFDM.jacobian (and StackedGMR.jacobian, _WSAQF.hessian under it) against central
    differences of predict, away from the correction's switch and the WSAQF's kinks."""
    model = CLFDM(**{**fitted.get_params(), "rho_form": rho_form})
    model.__dict__.update({k: v for k, v in vars(fitted).items() if k.endswith("_")})
    X = np.random.default_rng(4).uniform(-45, 45, size=(300, 2))
    J = model.jacobian(X)
    assert J.shape == (300, 2, 2)
    h = 1e-5
    numeric = np.stack([(model.predict(X + h * e) - model.predict(X - h * e)) / (2 * h)
                        for e in np.eye(2)], axis=2)
    rel = np.abs(J - numeric).max(axis=(1, 2)) / (np.abs(numeric).max(axis=(1, 2)) + 1e-9)
    assert np.median(rel) < 1e-7 and np.mean(rel < 1e-5) > 0.97
    gmr = model.gmr_.jacobian(X)
    numeric_gmr = np.stack([(model.gmr_(X + h * e) - model.gmr_(X - h * e)) / (2 * h)
                            for e in np.eye(2)], axis=2)
    np.testing.assert_allclose(gmr, numeric_gmr, rtol=1e-5, atol=1e-6 * np.abs(numeric_gmr).max())
