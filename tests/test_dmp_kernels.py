"""DMP's compiled DOP853 and rhs (methods/dmp/kernels.py) against scipy and numpy.

``DMP._rhs`` runs the numba rhs; ``DMP._numpy_rhs`` is the same transformation system in
numpy. They agree to rounding (a loop sums in another order than BLAS) on 1-, 2- and 7-D
fits, at phases from the start to far past the movement, on states near and far from rest.
The compiled DOP853 gives scipy's integration (to rounding while the step sequences agree,
within scipy's own error where an accept/reject decision flips); what rollouts use matches
the code before (scipy on the numpy rhs).
"""

import pickle

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lfdbench import Demonstration
from lfdbench.methods.dmp import DMP
from lfdbench.tasks.lasa import LASA


def _demo(n_dims: int, seed: int = 0) -> Demonstration:
    """A smooth movement of ``n_dims`` dimensions (tens of mm) ending at the origin."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 400)
    u = t / t[-1]
    x0 = rng.normal(size=n_dims) * 30.0
    bend = rng.normal(size=n_dims) * 10.0
    x = (1 - u[:, None] ** 2) ** 2 * (x0[None, :] + bend[None, :] * np.sin(3 * np.pi * u)[:, None])
    return Demonstration(t=t, x=x, xdot=np.gradient(x, t, axis=0), name=f"d{n_dims}")


@pytest.fixture(scope="module")
def angle():
    return LASA(shape="Angle").load()


@pytest.fixture(scope="module")
def fitted(angle):
    return DMP().fit(angle.fit_sets()["main"])


@pytest.mark.parametrize("n_dims, params", [(1, {}), (2, {"regression": "lstsq"}),
                                            (7, {"n_basis": 40, "amplitude_scaling": "none"})])
def test_kernel_matches_the_numpy_rhs(n_dims, params):
    model = DMP(**params).fit([_demo(n_dims)])
    compiled, reference = model._rhs(), model._numpy_rhs()
    rng = np.random.default_rng(1)
    m = 1 + n_dims
    tau = model.tau_
    for time_ in (0.0, 1e-3 * tau, 0.37 * tau, tau, 3.0 * tau, 30.0 * tau):
        for scale in (0.0, 1.0, 1e3):
            state = rng.normal(size=2 * m) * scale
            state[0] += 1.0
            a, b = compiled(time_, state), reference(time_, state)
            assert a.shape == b.shape == (2 * m,)
            size = np.max(np.abs(b)) or 1.0
            assert np.max(np.abs(a - b)) <= 1e-12 * size, (time_, scale, a - b)


@pytest.mark.parametrize("shape", ["Angle", "Sshape"])
def test_responses_match_scipy_on_the_numpy_rhs(shape):
    """What rollouts use (the compiled DOP853) against the code before (scipy's DOP853 on
    the numpy rhs): the same integration to rounding. Sshape's forcing weights (~2e4)
    amplify rounding most: a 1-ulp perturbation of scipy's own rhs moves it by ~1e-10."""
    task = LASA(shape=shape).load()
    model = DMP().fit(task.fit_sets()["main"])
    demo = task.fit_sets()["main"][0]
    rel = np.arange(0.0, 30 * demo.duration, demo.dt)
    new = model._unit_responses(rel)
    old = model._integrate_responses(rel, model._numpy_rhs())
    for a, b in zip(new, old):
        assert a.shape == b.shape
        assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(b))


def _dop853(model, rel, rtol, atol):
    from lfdbench.methods.dmp import kernels as _dmp_kernels

    alpha_z, beta_z, alpha_s = model._constants()
    state0 = model._response_start()
    h_abs = _dmp_kernels.initial_step(model._rhs(), 0.0, state0, rel[-1], rtol, atol)
    return _dmp_kernels.dop853(rel, state0, h_abs, rtol, atol, alpha_z, beta_z, alpha_s,
                               model.tau_, *model._kernel_arrays(), *_dmp_kernels.tableau())


@pytest.mark.parametrize("n_dims, rtol, atol", [(1, 1e-8, 1e-8), (2, 1e-5, 1e-9),
                                                (7, 1e-11, 1e-11), (2, 1e-3, 1e-6)])
def test_compiled_dop853_is_scipys_integration(n_dims, rtol, atol):
    """Same rhs (the kernel), scipy's DOP853 and the compiled one, on uneven output times.

    The error estimate cancels ~8 digits, so the step sizes drift apart at ~1e-9 relative and
    now and then an accept/reject decision near the tolerance flips (the 1-D case here: one
    more rejected step); where none flips the outputs agree to rounding. Either way the
    compiled integration is as accurate as scipy's against a tight solution, and takes
    about as many rhs calls."""
    model = DMP().fit([_demo(n_dims, seed=n_dims)])
    rng = np.random.default_rng(n_dims)
    rel = np.concatenate([[0.0], np.sort(rng.uniform(0.0, 20 * model.tau_, 700))])
    Y, filled, n_calls = _dop853(model, rel, rtol, atol)
    y0 = Y[:, 0].copy()
    ref = solve_ivp(model._rhs(), (0.0, rel[-1]), y0, method="DOP853", t_eval=rel, rtol=rtol,
                    atol=atol)
    tight = solve_ivp(model._rhs(), (0.0, rel[-1]), y0, method="DOP853", t_eval=rel,
                      rtol=1e-13, atol=1e-13)
    assert ref.status == 0 and filled == len(rel)
    assert abs(n_calls - ref.nfev) <= 0.01 * ref.nfev
    scale = np.max(np.abs(ref.y))
    scipy_error = np.max(np.abs(ref.y - tight.y))
    assert np.max(np.abs(Y - ref.y)) <= max(scipy_error, 1e-10 * scale)
    assert np.max(np.abs(Y - tight.y)) <= 1.5 * scipy_error + 1e-12 * scale
    assert np.array_equal(Y[:, 0], ref.y[:, 0])  # the start, exactly


def test_a_nan_forcing_term_fails_the_rollout(angle):
    """NaN weights: every error norm is NaN, so is the first step size (scipy's loop would
    never end there); the compiled integration stops at once and the rollout says so."""
    rel = np.linspace(0.0, 3.0, 50)
    model = DMP().fit(angle.fit_sets()["main"])
    model.weights_ = np.full_like(model.weights_, np.nan)
    _, filled, _ = _dop853(model, rel, model.rtol, model.atol)
    assert filled == 0
    (traj,) = model.rollout(angle.demos_[0].x[:1], rel)
    assert traj.status == "solver_failed" and traj.message == "DMP integration failed"


def test_pickling_round_trip_gives_identical_rollouts(fitted, angle):
    demo = angle.fit_sets()["main"][0]
    t = np.arange(0.0, 30 * demo.duration, demo.dt)
    before = fitted.rollout(demo.x[:1], t, goal_radius=1.0)[0]
    loaded = pickle.loads(pickle.dumps(fitted))
    after = loaded.rollout(demo.x[:1], t, goal_radius=1.0)[0]
    assert np.array_equal(before.x, after.x) and np.array_equal(before.xdot, after.xdot)
    assert (before.status, before.t_goal) == (after.status, after.t_goal)
