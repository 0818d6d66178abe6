"""SEDS (methods/gmr/seds.py): stability conditions, convergence on Angle, gradients, contract."""

import numpy as np
import pytest

import lfdbench
from lfdbench import ConfigError, Demonstration, InvalidDemonstrationError, registry
from lfdbench.configs import config_node
from lfdbench.methods.gmr import SEDS
from lfdbench.methods.gmr import seds as seds_module
from lfdbench.tasks.lasa import LASA


@pytest.fixture(scope="module")
def angle():
    return LASA(shape="Angle").load()


@pytest.fixture(scope="module")
def fitted(angle):
    return SEDS().fit(angle.fit_sets()["main"])


def _spiral_demos(n_demos=3, n_steps=120):
    """Small synthetic 2-D set: spirals into the origin under a stable linear system."""
    A = np.array([[-1.0, -2.0], [2.0, -1.0]])
    t = np.linspace(0.0, 3.0, n_steps)
    demos = []
    for i, angle0 in enumerate(np.linspace(0.3, 2.0, n_demos)):
        x0 = 30.0 * np.array([np.cos(angle0), np.sin(angle0)])
        w, V = np.linalg.eig(A)
        coef = np.linalg.solve(V, x0)
        x = np.real((V[None] * (coef * np.exp(np.outer(t, w)))[:, None, :]).sum(axis=2))
        demos.append(Demonstration(t, x, x @ A.T, f"spiral{i}"))
    return demos


def _check_stability_conditions(model):
    d = model.n_dims_
    for k in range(len(model.priors_)):
        cov = model.covariances_[k]
        np.linalg.cholesky(cov[:d, :d])  # Sigma_x positive definite
        np.linalg.cholesky(cov[d:, d:] - model.A_[k] @ cov[:d, :d] @ model.A_[k].T)
        # A_k is the GMR gain of the stored mixture, and b_k = 0
        assert np.allclose(cov[d:, :d] @ np.linalg.inv(cov[:d, :d]), model.A_[k], atol=1e-8)
        assert np.allclose(model.means_[k, d:], model.A_[k] @ model.means_[k, :d], atol=1e-8)
        assert np.linalg.eigvalsh(model.A_[k] + model.A_[k].T).max() < 0
    assert np.isclose(model.priors_.sum(), 1.0) and np.all(model.priors_ > 0)


def test_constraints_hold_after_fit(fitted):
    _check_stability_conditions(fitted)
    check = fitted.fit_info_["constraints"]
    assert check["satisfied"]
    assert check["max_eig_sym_A"] == pytest.approx(
        max(np.linalg.eigvalsh(a + a.T).max() for a in fitted.A_))
    assert check["max_eig_sym_A"] < 0 and check["min_eig_sigma"] > 0
    opt = fitted.fit_info_["optimizer"]
    assert opt["objective_final"] < opt["objective_initial"]
    assert opt["n_iter"] >= 1


def test_lyapunov_function_decreases_everywhere(fitted):
    # V(x) = |x|^2: dV/dt = 2 x^T f(x) = 2 sum_k h_k x^T A_k x < 0 away from the origin
    rng = np.random.default_rng(0)
    X = np.vstack([rng.uniform(-80, 40, size=(500, 2)), rng.normal(size=(50, 2)) * 1e4])
    assert np.all(np.sum(X * fitted.predict(X), axis=1) < 0)
    assert np.allclose(fitted.predict(np.zeros((1, 2))), 0.0)


def test_angle_grid_and_demo_starts_reach_the_goal(angle, fitted):
    first = angle.demos_[0]
    axes = [np.linspace(np.floor(first.x[:, j].min()), np.ceil(first.x[:, j].max()), 4)
            for j in range(2)]
    starts = np.array([[a, b] for a in axes[0] for b in axes[1]])
    t_grid = np.arange(0.0, 30 * first.duration, first.dt)
    grid = fitted.rollout(starts, t_grid, goal_radius=1.0, bound=1e5)
    assert [tr.status for tr in grid] == ["goal"] * 16
    for d in angle.demos_:
        (traj,) = fitted.rollout(d.x[:1], np.arange(0.0, 30 * d.duration, d.dt),
                                 goal_radius=1.0, bound=1e5)
        assert traj.reached_goal, (d.name, traj.status, np.linalg.norm(traj.x[-1]))


def test_predict_is_vectorised_and_finite(fitted):
    rng = np.random.default_rng(1)
    X = rng.uniform(-60, 20, size=(40, 2))
    batch = fitted.predict(X)
    assert batch.shape == (40, 2)
    rows = np.vstack([fitted.predict(x[None]) for x in X])
    assert np.allclose(batch, rows)
    far = fitted.predict(np.array([[1e8, -1e8], [-1e12, 3.0]]))
    assert np.all(np.isfinite(far))


def test_predict_is_the_mixture_of_linear_systems(fitted):
    """predict (the GMR evaluator CLF-DM shares) is sum_k h_k(x) A_k x, and 0 at the goal."""
    from scipy.stats import multivariate_normal

    d = fitted.n_dims_
    rng = np.random.default_rng(2)
    X = np.vstack([rng.uniform(-80, 40, size=(300, d)), rng.normal(scale=1e-3, size=(20, d))])
    dens = np.stack([p * multivariate_normal(m[:d], c[:d, :d]).pdf(X) for p, m, c in
                     zip(fitted.priors_, fitted.means_, fitted.covariances_)], axis=1)
    h = dens / dens.sum(axis=1, keepdims=True)
    ref = np.einsum("nk,kij,nj->ni", h, fitted.A_, X)
    rel = np.linalg.norm(fitted.predict(X) - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert rel.max() < 1e-12, rel.max()
    assert np.array_equal(fitted.predict(np.zeros((1, d))), np.zeros((1, d)))


@pytest.mark.parametrize("objective", ["mse", "likelihood"])
@pytest.mark.parametrize("stability", ["constraints", "parametrization"])
def test_analytic_gradient_matches_central_differences(objective, stability):
    rng = np.random.default_rng(2)
    X = rng.normal(size=(40, 2))
    V = X @ np.array([[-1.0, 0.4], [-0.3, -0.6]]).T + 0.1 * rng.normal(size=(40, 2))
    layout = seds_module._Layout(3, 2, objective, stability)
    theta = 0.5 * rng.normal(size=layout.size)

    def value(th):
        return seds_module._objective_and_grad(th, layout, X, V, 1e-6, 1e-3)[0]

    grad = seds_module._objective_and_grad(theta, layout, X, V, 1e-6, 1e-3)[1]
    step = 1e-6
    numeric = np.array([(value(theta + step * e) - value(theta - step * e)) / (2 * step)
                        for e in np.eye(layout.size)])
    assert np.allclose(grad, numeric, rtol=1e-5, atol=1e-6)


def test_constraint_jacobian_matches_central_differences():
    rng = np.random.default_rng(3)
    layout = seds_module._Layout(3, 2, "mse", "constraints")
    theta = rng.normal(size=layout.size)
    c, jac = seds_module._stability_constraints(theta, layout, 1e-3)
    step = 1e-6
    numeric = np.array([(seds_module._stability_constraints(theta + step * e, layout, 1e-3)[0]
                         - seds_module._stability_constraints(theta - step * e, layout, 1e-3)[0])
                        / (2 * step) for e in np.eye(layout.size)]).T
    assert np.allclose(jac, numeric, atol=1e-6)


@pytest.mark.parametrize("params", [
    {"objective": "likelihood"},
    {"stability": "parametrization"},
    {"objective": "likelihood", "stability": "parametrization"},
    {"objective": "mse", "stability": "constraints"},
])
def test_variants_fit_stable_models_on_a_small_set(params):
    demos = _spiral_demos()
    model = SEDS(n_components=3, subsample=4, max_iter=200, **params).fit(demos)
    _check_stability_conditions(model)
    assert model.fit_info_["constraints"]["satisfied"]
    assert model.fit_info_["constraints"]["margin_met"] or params.get("stability") != "parametrization"
    # the demonstrations' own linear field is in the model class: fitted velocities are close
    X = np.vstack([d.x for d in demos])
    V = np.vstack([d.xdot for d in demos])
    rel = np.linalg.norm(model.predict(X) - V) / np.linalg.norm(V)
    assert rel < 0.25, rel


def test_too_few_samples_for_k_gives_one_clear_error():
    t = np.linspace(0.0, 1.0, 12)
    x = np.c_[np.linspace(-10, 0, 12), np.linspace(5, 0, 12)]
    demo = Demonstration(t, x, np.gradient(x, t, axis=0), "short")
    with pytest.raises(InvalidDemonstrationError, match=r"K=6 .*give 12 after"):
        SEDS(n_components=6, subsample=1, tol_cutting=0.0).fit([demo])


@pytest.mark.parametrize("params, match", [
    ({"objective": "direction"}, "objective"),
    ({"stability": "penalty"}, "stability"),
    ({"n_components": 0}, "n_components"),
    ({"subsample": 0}, "subsample"),
    ({"stability_margin": 0.0}, "stability_margin"),
    ({"max_iter": 2.5}, "max_iter"),
])
def test_bad_parameters_raise_config_error(params, match):
    with pytest.raises(ConfigError, match=match):
        SEDS(**params).fit(_spiral_demos())


def test_contract_params_clone_and_round_trip(fitted, tmp_path):
    model = SEDS(n_components=4, objective="likelihood", seed=3)
    assert set(vars(model)) == set(model.get_params())  # the constructor only stores params
    assert not model.is_fitted()
    assert model.fit(_spiral_demos()) is model
    clone = fitted.clone()
    assert clone.get_params() == fitted.get_params() and not clone.is_fitted()
    loaded = lfdbench.load_model(fitted.save(tmp_path / "seds.pkl"))
    X = np.random.default_rng(4).uniform(-50, 10, size=(20, 2))
    assert np.array_equal(loaded.predict(X), fitted.predict(X))
    assert "objective" in fitted.choices() and "preprocessing" in fitted.choices()


def test_same_seed_same_model(angle):
    demos = _spiral_demos()
    a = SEDS(n_components=3, max_iter=50, seed=5).fit(demos)
    b = SEDS(n_components=3, max_iter=50, seed=5).fit(demos)
    assert np.allclose(a.A_, b.A_) and np.allclose(a.means_, b.means_)


def test_generated_config_matches_constructor():
    cfg = config_node("method", SEDS)
    assert cfg.pop("name") == "seds"
    model = registry.make("method", "seds", cfg)
    assert model.get_params() == SEDS().get_params()
