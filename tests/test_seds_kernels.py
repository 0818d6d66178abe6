"""SEDS's compiled field (methods/gmr/kernels.py: gmr_predict, gmr_jacobian) against numpy.

``SEDS.predict`` / ``jacobian`` run the numba GMR kernels; ``_numpy_predict`` /
``_numpy_jacobian`` are StackedGMR's numpy formulas. They agree to rounding on points near
the data, far from every component (where every density but the nearest underflows), at the
goal and on non-finite states, in 2-D and 3-D; the GMR kernels also match on CLF-DM's mixture,
whose offsets b_k are not zero.
"""

import pickle

import numpy as np
import pytest

from lfdbench import load_model
from lfdbench.checks import synthetic_demos
from lfdbench.methods.gmr import CLFDM, SEDS
from test_clfdm_kernels import RTOL, _assert_same, _demos, _points

_MODELS = {}


def _model(n_dims: int) -> SEDS:
    """A fitted SEDS (K = 3), cached per module run."""
    if n_dims not in _MODELS:
        _MODELS[n_dims] = SEDS(n_components=3, max_iter=200).fit(_demos(n_dims))
    return _MODELS[n_dims]


def _underflowing(gmr, X: np.ndarray) -> np.ndarray:
    """Rows of ``X`` where some component's shifted density underflows to 0 (numpy)."""
    n, k = gmr.n_dims, gmr.n_components
    white = (X @ gmr.white_w - gmr.white_b).reshape(len(X), k, n)
    log_p = gmr.log_const - 0.5 * np.einsum("nki,nki->nk", white, white)
    return (np.exp(log_p - log_p.max(axis=1, keepdims=True)) == 0).any(axis=1)


@pytest.mark.parametrize("n_dims", [2, 3])
def test_kernels_match_numpy(n_dims):
    model = _model(n_dims)
    X = _points(n_dims)
    with np.errstate(all="ignore"):
        ref_f, ref_j = model._numpy_predict(X), model._numpy_jacobian(X)
        under = _underflowing(model.gmr_, X)
    got_f, got_j = model.predict(X), model.jacobian(X)
    _assert_same(got_f, ref_f)
    _assert_same(got_j, ref_j)
    assert got_f.shape == X.shape and got_j.shape == (len(X), n_dims, n_dims)
    # the far states are where responsibilities underflow (and they still give finite fields)
    assert under[200:240].all() and np.isfinite(got_f[200:240]).all()
    assert np.isfinite(got_j[200:240]).all()
    assert not np.isfinite(got_f[-6:-2]).any(axis=1).all()
    assert np.isnan(got_f[-3]).all()  # 1e200: every density underflows, 0/0 as in numpy


@pytest.mark.parametrize("n_dims", [2, 3])
def test_gmr_kernels_match_numpy_with_offsets(n_dims):
    """CLF-DM's StackedGMR (b_k != 0, from EM) through the same kernels SEDS uses."""
    from lfdbench.methods.gmr.kernels import gmr_arrays, gmr_jacobian, gmr_predict

    gmr = CLFDM(n_components=3).fit(_demos(n_dims)).gmr_
    assert np.abs(gmr.offset).max() > 1e-3
    X = _points(n_dims, seed=1)
    args = gmr_arrays(gmr)
    with np.errstate(all="ignore"):
        _assert_same(gmr_predict(X, *args), gmr(X))
        _assert_same(gmr_jacobian(X, *args), gmr.jacobian(X))


def test_goal_is_a_zero_of_the_kernel_field():
    model = _model(2)
    goal = np.zeros((1, 2))
    assert np.array_equal(model.predict(goal), np.zeros((1, 2)))  # b_k = 0: exactly
    np.testing.assert_allclose(model.jacobian(goal), model._numpy_jacobian(goal), rtol=RTOL,
                               atol=RTOL * np.abs(model._numpy_jacobian(goal)).max())


@pytest.mark.parametrize("n_dims", [2, 3])
def test_kernel_jacobian_matches_central_differences_of_the_kernel_field(n_dims):
    model = _model(n_dims)
    X = np.random.default_rng(4).uniform(-45, 45, size=(300, n_dims))
    J = model.jacobian(X)
    h = 1e-4
    numeric = np.stack([(model.predict(X + h * e) - model.predict(X - h * e)) / (2 * h)
                        for e in np.eye(n_dims)], axis=2)
    rel = np.abs(J - numeric).max(axis=(1, 2)) / (np.abs(numeric).max(axis=(1, 2)) + 1e-9)
    assert np.max(rel) < 1e-6, np.sort(rel)[-5:]


def test_every_layout_and_dtype_gives_the_same_numbers():
    model = _model(2)
    X = np.random.default_rng(2).normal(scale=30, size=(20, 2))
    ref, ref_j = model.predict(X), model.jacobian(X)
    fortran = np.asfortranarray(X)
    frozen = X.copy()
    frozen.flags.writeable = False
    strided = np.repeat(X, 2, axis=1)[:, ::2]
    assert not strided.flags.c_contiguous and np.array_equal(strided, X)
    for variant in (fortran, frozen, strided, list(X)):
        np.testing.assert_array_equal(model.predict(variant), ref)
        np.testing.assert_array_equal(model.jacobian(variant), ref_j)
    np.testing.assert_array_equal(model.predict(X[3]), ref[3:4])  # one state: one row
    ints = np.round(X).astype(int)
    np.testing.assert_array_equal(model.predict(ints), model.predict(np.round(X)))
    assert model.predict(np.empty((0, 2))).shape == (0, 2)
    assert model.jacobian(np.empty((0, 2))).shape == (0, 2, 2)
    with pytest.raises(ValueError, match="shape"):
        model.predict(np.zeros((3, 3)))  # the kernel would read past the fitted arrays
    with pytest.raises(ValueError, match="shape"):
        model.jacobian(np.zeros((2, 2, 2)))


def test_pickled_model_has_no_compiled_state_and_predicts_identically(tmp_path):
    model = _model(2)
    X = _points(2, seed=5)
    with np.errstate(all="ignore"):
        before, before_j = model.predict(X), model.jacobian(X)
    assert "_kernel_args" in vars(model)  # built on first use
    copy = pickle.loads(pickle.dumps(model))
    assert "_kernel_args" not in vars(copy) and "_kernel_args" in vars(model)
    np.testing.assert_array_equal(copy.predict(X), before)
    np.testing.assert_array_equal(copy.jacobian(X), before_j)
    loaded = load_model(model.save(tmp_path / "model.pkl"))
    np.testing.assert_array_equal(loaded.predict(X), before)
    np.testing.assert_array_equal(loaded.jacobian(X), before_j)


def test_refit_reaches_the_kernel():
    model = SEDS(n_components=3, max_iter=100).fit(synthetic_demos())
    X = np.random.default_rng(3).normal(scale=30, size=(100, 2))
    first = model.predict(X)
    model.fit(synthetic_demos(n_demos=4))  # other data: another field
    _assert_same(model.predict(X), model._numpy_predict(X))
    _assert_same(model.jacobian(X), model._numpy_jacobian(X))
    assert np.abs(model.predict(X) - first).max() > 1e-3


def test_fit_records_the_compiled_field():
    model = _model(2)
    field = model.fit_info_["field"]
    import numba

    assert field["numba"] == numba.__version__ and field["load_s"] > 0
    assert "kernels" in field["kernel"]
    assert f"numba {numba.__version__}" in model.choices()["prediction"]
    assert "compiled" in model.choices()["prediction"]
