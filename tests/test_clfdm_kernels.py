"""CLF-DM's compiled field (methods/gmr/kernels.py) against its numpy reference.

``CLFDM.predict`` / ``jacobian`` run the numba kernels; ``_numpy_predict`` /
``_numpy_jacobian`` are the same formulas on StackedGMR and _WSAQF. They agree to rounding
(a loop sums in another order than BLAS) on points near the data, far from every component,
at the goal and on non-finite states, in 2-D, 3-D and 7-D, for both rho forms and for 0, 1
and 2 asymmetric terms.
"""

import pickle

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lfdbench import Demonstration, load_model
from lfdbench.checks import synthetic_demos
from lfdbench.methods.gmr import CLFDM

RTOL = 1e-12


def _demos(n_dims: int, n_demos: int = 3, n_steps: int = 150, seed: int = 0):
    """Demonstrations of a contracting rotation in ``n_dims`` (tens of mm), ending at 0."""
    if n_dims == 2:
        return synthetic_demos()
    rng = np.random.default_rng(seed)
    S = rng.normal(size=(n_dims, n_dims))
    A = -np.eye(n_dims) + 0.8 * (S - S.T)
    t = np.linspace(0.0, 5.0, n_steps)
    demos = []
    for k in range(n_demos):
        x0 = rng.normal(size=n_dims)
        x0 *= 30.0 / np.linalg.norm(x0)
        sol = solve_ivp(lambda _t, x: A @ x - 0.001 * (x @ x) * x, (0.0, t[-1]), x0, t_eval=t,
                        rtol=1e-9, atol=1e-9)
        x = sol.y.T - sol.y.T[-1] * np.linspace(0, 1, n_steps)[:, None] ** 4
        demos.append(Demonstration(t=t, x=x, xdot=np.gradient(x, t, axis=0), name=f"d{k}"))
    return demos


_MODELS = {}


def _model(n_dims: int, n_asym: int = 1) -> CLFDM:
    """A fitted model (K = 3), cached per module run."""
    key = (n_dims, n_asym)
    if key not in _MODELS:
        _MODELS[key] = CLFDM(n_components=3, n_asymmetric=n_asym).fit(_demos(n_dims))
    return _MODELS[key]


def _variant(base: CLFDM, rho_form: str = "code", speed: float = 1.0) -> CLFDM:
    """``base``'s fitted state with another correction (it is computed online only):
    ``rho0 = speed`` for the code's form (a speed in mm/s), and for the paper's the rho0
    that gives about that speed along a typical grad V of the states tested."""
    rho0 = speed
    if rho_form == "paper":
        g = base.energy_.grad(_points(base.gmr_.n_dims)[:200])
        rho0 = speed * base.energy_scale_ * float(np.median(np.linalg.norm(g, axis=1)))
    model = CLFDM(**{**base.get_params(), "rho_form": rho_form, "rho0": rho0})
    model.__dict__.update({k: v for k, v in vars(base).items() if k.endswith("_")})
    return model


def _points(n_dims: int, seed: int = 0) -> np.ndarray:
    """States near the data, far from every component, the goal, tiny and non-finite ones."""
    rng = np.random.default_rng(seed)
    near = rng.normal(scale=30.0, size=(200, n_dims))
    far = rng.normal(size=(40, n_dims)) * np.repeat([1e3, 1e5, 1e7, 1e9], 10)[:, None]
    odd = np.zeros((8, n_dims))
    odd[1, 0] = 1e-300
    odd[2, 0] = np.nan
    odd[3, 0] = np.inf
    odd[4, 0], odd[4, -1] = -np.inf, np.inf
    odd[5, :] = np.nan
    odd[6, 0] = 1e200  # its squares overflow to inf
    odd[7, 0] = -1e160
    return np.vstack([near, far, odd])


def _active(model: CLFDM, X: np.ndarray) -> np.ndarray:
    """Where the correction is on (numpy): excess > 0 and |grad V| > 0."""
    F, g = model.gmr_(X), model.energy_.grad(X)
    g2 = np.sum(g * g, axis=1)
    with np.errstate(invalid="ignore"):
        return (np.sum(g * F, axis=1) + model._rho(X, g2) > 0) & (g2 > 0)


def _assert_same(got: np.ndarray, ref: np.ndarray):
    """Equal to rounding: the same non-finite entries (NaN, +-inf) and finite entries within
    ``RTOL`` of the entry or of the largest finite magnitude of the point's row."""
    assert got.shape == ref.shape and got.dtype == ref.dtype
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_array_equal(np.isposinf(got), np.isposinf(ref))
    np.testing.assert_array_equal(np.isneginf(got), np.isneginf(ref))
    fin = np.isfinite(ref)
    rows = np.where(fin, np.abs(ref), 0.0).reshape(len(ref), -1).max(axis=1)
    rows = rows.reshape((-1,) + (1,) * (ref.ndim - 1))
    tol = RTOL * (np.abs(ref) + rows)
    bad = fin & ~(np.abs(got - ref) <= tol)
    assert not bad.any(), (f"{bad.sum()} entries differ; worst relative difference "
                           f"{np.max(np.abs(got - ref)[fin] / (tol[fin] / RTOL)):.3g}")


@pytest.mark.parametrize("n_dims,n_asym", [(2, 0), (2, 1), (2, 2), (3, 1), (7, 2)])
@pytest.mark.parametrize("rho_form", ["code", "paper"])
@pytest.mark.parametrize("speed", [1.0, 40.0])
def test_kernels_match_numpy(n_dims, n_asym, rho_form, speed):
    model = _variant(_model(n_dims, n_asym), rho_form, speed)
    X = _points(n_dims)
    with np.errstate(all="ignore"):
        ref_f, ref_j = model._numpy_predict(X), model._numpy_jacobian(X)
        active = _active(model, X)
    got_f, got_j = model.predict(X), model.jacobian(X)
    _assert_same(got_f, ref_f)
    _assert_same(got_j, ref_j)
    assert got_f.shape == X.shape and got_j.shape == (len(X), n_dims, n_dims)
    # the correction's both branches are exercised (the default rho0 seldom acts on these
    # fields), and non-finite states stay non-finite
    if speed > 1:
        assert 0.1 < active[:200].mean() < 0.9, active[:200].mean()
    assert not np.isfinite(got_f[-6:-2]).any(axis=1).all()
    assert np.isnan(got_f[-3]).all()  # 1e200: every density underflows, 0/0 as in numpy


@pytest.mark.parametrize("rho_form", ["code", "paper"])
def test_goal_gets_no_correction(rho_form):
    """At the goal grad V = 0: lam = 0, the field is the GMR's there (no 0/0)."""
    model = _variant(_model(2), rho_form, 40.0)
    goal = np.zeros((1, 2))
    np.testing.assert_allclose(model.predict(goal), model.base_field(goal), rtol=RTOL, atol=0)
    np.testing.assert_allclose(model.jacobian(goal), model.gmr_.jacobian(goal), rtol=RTOL,
                               atol=RTOL * np.abs(model.gmr_.jacobian(goal)).max())
    assert np.isfinite(model.jacobian(goal)).all()


@pytest.mark.parametrize("n_dims", [2, 3])
@pytest.mark.parametrize("rho_form", ["code", "paper"])
def test_kernel_jacobian_matches_central_differences_of_the_kernel_field(n_dims, rho_form):
    model = _variant(_model(n_dims), rho_form, 40.0)
    X = np.random.default_rng(4).uniform(-45, 45, size=(300, n_dims))
    active = _active(model, X)
    assert 0.1 < active.mean() < 0.9, active.mean()
    J = model.jacobian(X)
    h = 1e-5
    numeric = np.stack([(model.predict(X + h * e) - model.predict(X - h * e)) / (2 * h)
                        for e in np.eye(n_dims)], axis=2)
    rel = np.abs(J - numeric).max(axis=(1, 2)) / (np.abs(numeric).max(axis=(1, 2)) + 1e-9)
    # away from the switch and the WSAQF's kinks (where a difference straddles them)
    assert np.median(rel[active]) < 1e-7 and np.mean(rel < 1e-5) > 0.97, np.sort(rel)[-10:]


def test_every_layout_and_dtype_gives_the_same_numbers():
    model = _model(2)
    X = np.random.default_rng(2).normal(scale=30, size=(20, 2))
    ref = model.predict(X)
    ref_j = model.jacobian(X)
    fortran = np.asfortranarray(X)
    frozen = X.copy()
    frozen.flags.writeable = False
    strided = np.repeat(X, 2, axis=1)[:, ::2]  # a view, not contiguous
    assert not strided.flags.c_contiguous and np.array_equal(strided, X)
    for variant in (fortran, frozen, strided, list(X)):
        np.testing.assert_array_equal(model.predict(variant), ref)
        np.testing.assert_array_equal(model.jacobian(variant), ref_j)
    ints = np.round(X).astype(int)
    np.testing.assert_array_equal(model.predict(ints), model.predict(np.round(X)))
    assert model.predict(np.empty((0, 2))).shape == (0, 2)
    assert model.jacobian(np.empty((0, 2))).shape == (0, 2, 2)
    with pytest.raises(ValueError, match="shape"):
        model.predict(np.zeros(2))
    with pytest.raises(ValueError, match="shape"):
        model.jacobian(np.zeros((3, 3)))


def test_pickled_model_has_no_compiled_state_and_predicts_identically(tmp_path):
    model = _model(2)
    X = _points(2, seed=5)
    before, before_j = model.predict(X), model.jacobian(X)
    assert "_kernel_args" in vars(model)  # built on first use
    copy = pickle.loads(pickle.dumps(model))
    assert "_kernel_args" not in vars(copy) and "_kernel_args" in vars(model)
    np.testing.assert_array_equal(copy.predict(X), before)
    np.testing.assert_array_equal(copy.jacobian(X), before_j)
    loaded = load_model(model.save(tmp_path / "model.pkl"))
    np.testing.assert_array_equal(loaded.predict(X), before)


def test_refit_and_changed_rho_parameters_reach_the_kernel():
    model = CLFDM(n_components=3).fit(synthetic_demos())
    X = np.random.default_rng(3).normal(scale=30, size=(100, 2))
    first = model.predict(X)
    model.fit(synthetic_demos(n_demos=4))  # other data: another field
    _assert_same(model.predict(X), model._numpy_predict(X))
    assert np.abs(model.predict(X) - first).max() > 1e-3
    model.rho0 = 25.0  # the correction is computed online from the parameters
    _assert_same(model.predict(X), model._numpy_predict(X))
    model.rho_form = "paper"
    _assert_same(model.predict(X), model._numpy_predict(X))
    _assert_same(model.jacobian(X), model._numpy_jacobian(X))


def test_fit_records_the_compiled_field():
    model = _model(2)
    field = model.fit_info_["field"]
    import numba

    assert field["numba"] == numba.__version__ and field["load_s"] > 0
    assert "kernels" in field["kernel"]
    assert f"numba {numba.__version__}" in model.choices()["field_evaluation"]
