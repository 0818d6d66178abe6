"""DMP plugin (methods/dmp/): reproduction, convergence and the method contract."""

import numpy as np
import pytest

import lfdbench
from lfdbench import ConfigError, Demonstration, registry
from lfdbench.configs import config_node
from lfdbench.methods.dmp import DMP
from lfdbench.tasks.lasa import LASA


@pytest.fixture(scope="module")
def angle():
    return LASA(shape="Angle").load()


@pytest.fixture(scope="module")
def fitted(angle):
    return DMP().fit(angle.fit_sets()["main"])


def _reproduce(model, demo):
    (traj,) = model.rollout(demo.x[:1], demo.t - demo.t[0])
    return traj


def test_reproduces_its_training_demonstration(angle, fitted):
    demo = angle.fit_sets()["main"][0]
    traj = _reproduce(fitted, demo)
    assert traj.x.shape == demo.x.shape and traj.status == "horizon"
    assert np.allclose(traj.x[0], demo.x[0])
    mean_error = np.mean(np.linalg.norm(traj.x - demo.x, axis=1))
    assert mean_error < 1.0, mean_error
    # at the demonstration's duration the DMP is at the goal (the demo ends at the origin)
    assert np.linalg.norm(traj.x[-1]) < 1.5


def test_converges_to_goal_after_duration(angle, fitted):
    demo = angle.fit_sets()["main"][0]
    t = np.linspace(0.0, 30 * demo.duration, 3000)
    (traj,) = fitted.rollout(demo.x[:1], t)
    assert np.linalg.norm(traj.x[-1]) < 1e-3
    assert np.linalg.norm(traj.xdot[-1]) < 1e-3
    # the goal can be moved: the same DMP converges to the new goal
    goal = np.array([5.0, -4.0])
    (moved,) = fitted.rollout(demo.x[:1], t, goal=goal)
    assert np.linalg.norm(moved.x[-1] - goal) < 1e-3


def test_velocity_is_the_derivative_of_the_path(angle, fitted):
    demo = angle.fit_sets()["main"][0]
    traj = _reproduce(fitted, demo)
    numeric = np.gradient(traj.x, traj.t, axis=0, edge_order=2)
    scale = np.abs(traj.xdot).max()
    assert np.max(np.abs(numeric[5:-5] - traj.xdot[5:-5])) < 0.02 * scale
    assert np.allclose(traj.xdot[0], 0.0)  # starts at rest


def test_batch_rollout_matches_single_starts(angle, fitted):
    starts = np.array([d.x[0] for d in angle.demos_[:3]])
    t = np.linspace(0.0, 3.0, 200)
    batch = fitted.rollout(starts, t)
    for start, traj in zip(starts, batch):
        (single,) = fitted.rollout(start[None], t)
        assert np.allclose(single.x, traj.x, atol=1e-9)


def test_goal_ball_stop_and_divergence_bound(angle, fitted):
    demo = angle.fit_sets()["main"][0]
    t = np.arange(0.0, 30 * demo.duration, demo.dt)
    (traj,) = fitted.rollout(demo.x[:1], t, goal_radius=1.0)
    assert traj.status == "goal" and traj.reached_goal
    assert np.linalg.norm(traj.x[-1]) <= 1.0 < np.linalg.norm(traj.x[-2])
    assert traj.t_goal == pytest.approx(traj.t[-1])
    (bounded,) = fitted.rollout(demo.x[:1], t, bound=10.0)  # the start is ~44 mm out
    assert bounded.status == "diverged" and not bounded.reached_goal


def test_demo_index_selects_the_training_demonstration(angle):
    train = angle.fit_sets()["main"]
    model = DMP(demo_index=2).fit(train)
    assert model.fit_info_["demo"] == train[2].name
    assert model.tau_ == pytest.approx(train[2].duration)
    traj = _reproduce(model, train[2])
    assert np.mean(np.linalg.norm(traj.x - train[2].x, axis=1)) < 1.0


def test_forcing_term_scales_with_goal_offset(angle):
    # the paper's (g - y0) factor: a start mirrored through the goal gives the mirrored path
    train = angle.fit_sets()["main"]
    model = DMP().fit(train)
    t = np.linspace(0.0, train[0].duration, 300)
    (path,) = model.rollout(train[0].x[:1], t)
    (mirrored,) = model.rollout(-train[0].x[:1], t)
    assert np.allclose(mirrored.x, -path.x, atol=1e-6)
    unscaled = DMP(amplitude_scaling="none").fit(train)
    (shifted,) = unscaled.rollout(-train[0].x[:1], t)
    assert not np.allclose(shifted.x, -path.x, atol=1.0)


def test_predict_is_not_a_field(fitted):
    with pytest.raises(NotImplementedError, match="time-indexed"):
        fitted.predict(np.zeros((3, 2)))


def test_contract_params_clone_and_round_trip(angle, fitted, tmp_path):
    model = DMP(n_basis=12, regression="lstsq", demo_index=1)
    assert model.get_params()["n_basis"] == 12 and not model.is_fitted()
    assert set(vars(model)) == set(model.get_params())  # the constructor only stores params
    assert model.fit(angle.fit_sets()["main"]) is model
    assert DMP.time_indexed and DMP.name == "dmp"
    clone = fitted.clone()
    assert clone.get_params() == fitted.get_params() and not clone.is_fitted()
    path = fitted.save(tmp_path / "dmp.pkl")
    loaded = lfdbench.load_model(path)
    demo = angle.fit_sets()["main"][0]
    assert np.array_equal(_reproduce(loaded, demo).x, _reproduce(fitted, demo).x)
    choices = fitted.choices()
    assert choices["alpha_z"] == 25.0 and choices["beta_z"] == 6.25
    assert fitted.fit_info_["tau"] == pytest.approx(demo.duration)


def test_generated_config_matches_constructor():
    cfg = config_node("method", DMP)
    assert cfg.pop("name") == "dmp"
    model = registry.make("method", "dmp", cfg)
    assert model.get_params() == DMP().get_params()


@pytest.mark.parametrize("params, match", [
    ({"regression": "ridge"}, "regression"),
    ({"demo_index": 4}, "demo_index"),
    ({"n_basis": 1}, "n_basis"),
    ({"alpha_z": -1.0}, "alpha_z"),
    ({"amplitude_scaling": "max"}, "amplitude_scaling"),
])
def test_bad_parameters_raise_config_error(angle, params, match):
    with pytest.raises(ConfigError, match=match):
        DMP(**params).fit(angle.fit_sets()["main"])


def test_synthetic_one_dimensional_demo():
    # a 1-D minimum-jerk reach to the origin: reproduced almost exactly
    t = np.linspace(0.0, 1.0, 500)
    u = t / t[-1]
    x = (-10.0 * (1 - (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)))[:, None]
    xdot = np.gradient(x, t, axis=0, edge_order=2)
    model = DMP().fit([Demonstration(t, x, xdot, "reach")])
    (traj,) = model.rollout(x[:1], t)
    assert np.max(np.abs(traj.x - x)) < 0.1  # 1% of the 10 mm reach
