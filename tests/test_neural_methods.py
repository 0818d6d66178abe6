"""The neural plugins (methods/neural/: nnbc, sdsef, sdd) on LASA Angle with tiny training
budgets: the property each promises, determinism for a seed, and the contract.

Skipped as a whole without the optional extra (``pip install 'lfdbench[neural]'``).
"""

import numpy as np
import pytest

pytest.importorskip("jax")
pytest.importorskip("optax")

from lfdbench import grid_starts, load_model, registry  # noqa: E402
from lfdbench.checks import check_id, iter_checks  # noqa: E402

NEURAL = ["nnbc", "sdsef", "sdd"]
# a few hundred Adam steps at most on ~100 samples: seconds per fit, the properties still hold
TINY = {
    "nnbc": {"hidden": [32, 32], "n_iter": 300, "subsample": 40},
    "sdsef": {"n_layers": 4, "n_features": 16, "speed_hidden": 16, "n_iter": 60, "subsample": 40},
    "sdd": {"hidden": 32, "lyapunov_hidden": 16, "n_iter": 100, "subsample": 40},
}


@pytest.fixture(scope="module")
def angle():
    return registry.make("task", "lasa", {"shape": "Angle"}).load()


@pytest.fixture(scope="module")
def fitted(angle):
    return {name: registry.make("method", name, {**TINY[name], "seed": 0}).fit(angle.train_)
            for name in NEURAL}


def _grid_rollouts(model, task, horizon_factor=30):
    """The protocol's 16 grid rollouts: 30 T_1 at dt_1, stopped in the 1 mm goal ball."""
    d1 = task.demos_[0]
    dt = float(np.median(np.diff(d1.t)))
    t = np.arange(0.0, horizon_factor * (d1.t[-1] - d1.t[0]), dt)
    return model.rollout(grid_starts(d1.x), t, goal=np.zeros(2), goal_radius=1.0,
                         bound=1e3 * task.extent_)


def test_sdsef_every_grid_start_reaches_the_goal_in_latent_space(fitted, angle):
    model = fitted["sdsef"]
    rollouts = _grid_rollouts(model, angle)
    assert all(r.reached_goal for r in rollouts), [r.status for r in rollouts]
    for r in rollouts:
        dist = np.linalg.norm(model.latent_offset(r.x), axis=1)
        # the latent distance to the goal's image never grows (float32: 1e-6 relative slack)
        assert np.all(np.diff(dist) <= 1e-6 * dist[:-1] + 1e-7), np.diff(dist).max()
        assert dist[-1] < dist[0]


def test_sdsef_latent_velocity_points_at_the_goal_image_everywhere(fitted, angle):
    """The pulled-back field maps to y' = -s(x) grad Psi: d|y - y*|/dt < 0 off the goal, checked
    by central differences of the flow along f at random states far beyond the data."""
    model = fitted["sdsef"]
    rng = np.random.default_rng(1)
    X = rng.uniform(-3, 3, size=(200, 2)) * angle.extent_
    F = model.predict(X)
    h = 1e-3 / np.max(np.abs(F), axis=1, keepdims=True)  # steps of ~1e-3 mm
    dy = model.latent_offset(X)
    ydot = (model.latent_offset(X + h * F) - model.latent_offset(X - h * F)) / (2 * h)
    assert np.all(np.sum(dy * ydot, axis=1) < 0)


def test_sdd_lyapunov_function_decreases_along_every_grid_rollout(fitted, angle):
    model = fitted["sdd"]
    assert model.lyapunov_values(np.zeros((1, 2)))[0] == pytest.approx(0.0, abs=1e-7)
    # 5 T_1, not 30: the certified rate alpha = 0.01/s is slow, the decrease shows long before
    rollouts = _grid_rollouts(model, angle, horizon_factor=5)
    for r in rollouts:
        V = model.lyapunov_values(r.x)
        assert np.all(V[1:] > 0) and V[0] > 0
        # near the goal V falls by ~alpha V dt ~ 1e-9 between samples, below the float32
        # rounding of V = ReHU(g(x) - g(0)) + ...: g is O(1), so ~1e-7 absolute
        assert np.all(np.diff(V) <= 1e-4 * V[:-1] + 1e-7), (np.diff(V) / V[:-1]).max()
        assert V[-1] < V[0]


def test_sdd_projection_meets_the_decrease_condition_at_random_states(fitted, angle):
    """grad V . f <= -alpha V at states well beyond the data (V by central differences)."""
    model = fitted["sdd"]
    rng = np.random.default_rng(2)
    X = rng.uniform(-3, 3, size=(200, 2)) * angle.extent_
    F = model.predict(X)
    h = 1e-1 / np.max(np.abs(F), axis=1, keepdims=True)  # steps of ~0.1 mm
    Vdot = (model.lyapunov_values(X + h * F) - model.lyapunov_values(X - h * F)) / (2 * h[:, 0])
    V = model.lyapunov_values(X)
    assert np.all(Vdot <= -model.alpha * V * 0.5)


def test_nnbc_regresses_the_demonstrated_velocities(fitted, angle):
    model = fitted["nnbc"]
    X = np.vstack([d.x for d in angle.train_])
    V = np.vstack([d.xdot for d in angle.train_])
    rms_error = np.sqrt(np.mean(np.sum((model.predict(X) - V) ** 2, axis=1)))
    rms = np.sqrt(np.mean(np.sum(V ** 2, axis=1)))
    assert rms_error < 0.5 * rms
    info = model.fit_info()["training"]
    assert info["loss_best"] < 0.2 * info["loss_initial"]


@pytest.mark.parametrize("name", NEURAL)
def test_same_seed_same_bits_other_seed_other_model(name, angle, fitted):
    params = {**TINY[name], "n_iter": 5}
    first = registry.make("method", name, {**params, "seed": 3}).fit(angle.train_)
    again = registry.make("method", name, {**params, "seed": 3}).fit(angle.train_)
    other = registry.make("method", name, {**params, "seed": 4}).fit(angle.train_)
    leaves = lambda m: [np.asarray(a) for a in _leaves(m.params_)]
    assert all(np.array_equal(a, b) for a, b in zip(leaves(first), leaves(again)))
    assert not all(np.array_equal(a, b) for a, b in zip(leaves(first), leaves(other)))


def _leaves(tree):
    if isinstance(tree, dict):
        return [x for k in sorted(tree) for x in _leaves(tree[k])]
    if isinstance(tree, (list, tuple)):
        return [x for v in tree for x in _leaves(v)]
    return [tree]


@pytest.mark.parametrize("name", NEURAL)
def test_saved_model_predicts_the_same(name, fitted, angle, tmp_path):
    model = fitted[name]
    X = angle.demos_[4].x[::50]
    loaded = load_model(model.save(tmp_path / "model.pkl"))
    np.testing.assert_array_equal(loaded.predict(X), model.predict(X))
    assert model.choices() and model.fit_info()["seed"] == 0


def test_seed_none_takes_the_jobs_seed(angle):
    """seed=None resolves to 0 on its own (the runner fills in the job's seed)."""
    a = registry.make("method", "nnbc", {**TINY["nnbc"], "n_iter": 3}).fit(angle.train_)
    b = registry.make("method", "nnbc", {**TINY["nnbc"], "n_iter": 3, "seed": 0}).fit(angle.train_)
    assert a.fit_info()["seed"] == 0
    assert all(np.array_equal(x, y) for x, y in zip(_leaves(a.params_), _leaves(b.params_)))


@pytest.mark.slow
@pytest.mark.parametrize("name, label, check", list(iter_checks("method", NEURAL)), ids=check_id)
def test_neural_method_contract(name, label, check):
    check(name)


_FIT_AND_SAVE = """
import sys, numpy as np
from lfdbench import registry
task = registry.make("task", "lasa", {"shape": "Angle"}).load()
model = registry.make("method", "sdd", dict(hidden=16, lyapunov_hidden=8, n_iter=20,
                                            subsample=40, seed=0)).fit(task.train_)
leaves = model.params_["f"] + model.params_["V"]["W"]
np.savez(sys.argv[1], *[l[k] for l in leaves for k in sorted(l)], *model.params_["V"]["U"])
print(model.fit_info()["training"]["compilation_cache"])
"""


def test_compilation_cache_loads_the_same_program_in_a_new_process(tmp_path):
    """The persistent XLA cache: off, then cold (compiled and written), then warm (loaded by
    a new process, as a forked sweep job loads it): the same parameters bit for bit."""
    import os
    import subprocess
    import sys

    def fit(name, **env):
        out = subprocess.run([sys.executable, "-c", _FIT_AND_SAVE, str(tmp_path / name)],
                             env={**os.environ, "LFDBENCH_CACHE": str(tmp_path / "cache"), **env},
                             capture_output=True, text=True, check=True)
        with np.load(tmp_path / f"{name}.npz") as saved:
            return out.stdout.split()[-1], [saved[k] for k in sorted(saved.files)]

    off, cold, warm = fit("off", LFDBENCH_XLA_CACHE="0"), fit("cold"), fit("warm")
    assert (off[0], cold[0], warm[0]) == ("off", "miss", "hit")
    assert any((tmp_path / "cache" / "xla").iterdir())
    for a, b, c in zip(off[1], cold[1], warm[1]):
        assert np.array_equal(a, b) and np.array_equal(b, c)


_FIT_ON_CPUS = """
import hashlib, os, sys
import numpy as np
os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:int(sys.argv[1])]))
from lfdbench import registry
task = registry.make("task", "lasa", {"shape": "Angle"}).load()
model = registry.make("method", "nnbc", dict(hidden=[64, 64], n_iter=100, subsample=10,
                                             seed=0)).fit(task.train_)
print(model.fit_info()["xla_pool_threads"],
      hashlib.sha256(np.asarray(model.predict(task.train_[0].x)).tobytes()).hexdigest())
"""


def test_a_fit_is_the_same_whatever_the_number_of_cpus():
    """XLA's thread pool splits reductions by its size, the CPUs the process has when the
    backend starts: with the pool left to that, this fit differs between 1 and 2 CPUs."""
    import os
    import subprocess
    import sys

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs 2 CPUs to compare 1 and 2")
    outs = [subprocess.run([sys.executable, "-c", _FIT_ON_CPUS, n], capture_output=True,
                           text=True, check=True).stdout.split()[-2:] for n in ("1", "2")]
    assert outs[0] == outs[1] and outs[0][0] == "1"
