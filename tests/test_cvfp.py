"""VF-P and CVF-P (El Khadir et al. 2019): what the fitted fields do, and how fits fail."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from unittest import mock

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lfdbench import Demonstration
from lfdbench.errors import ConfigError, FitFailed
from lfdbench.methods.polyfield import CVFP, VFP
from lfdbench.methods.polyfield.contraction import contraction_matrices
from lfdbench.methods.polyfield.loss import QuadraticLoss

#: sym(A) has eigenvalues -1 and -1.5: x' = A x contracts at rate 1 with M = I
A_LINEAR = np.array([[-1.0, -2.0], [2.0, -1.5]])
ROTATION = np.array([[0.0, -1.0], [1.0, 0.0]])


def linear_demos(n_demos: int = 3) -> list[Demonstration]:
    t = np.linspace(0.0, 4.0, 400)
    demos = []
    for k in range(n_demos):
        ang = 2 * np.pi * k / n_demos + 0.4
        x0 = 30.0 * np.array([np.cos(ang), np.sin(ang)])
        sol = solve_ivp(lambda _t, x: A_LINEAR @ x, (0, 4.0), x0, t_eval=t, rtol=1e-11, atol=1e-11)
        x = sol.y.T
        demos.append(Demonstration(t, x, x @ A_LINEAR.T, name=f"lin{k}"))
    return demos


def circle_demo() -> list[Demonstration]:
    """The paper's Figure 2: one turn of x' = [[0, -1], [1, 0]] x from (1, 1)."""
    t = np.linspace(0.0, 2 * np.pi, 400)
    x = np.sqrt(2.0) * np.stack([np.cos(t + np.pi / 4), np.sin(t + np.pi / 4)], axis=1)
    return [Demonstration(t, x, x @ ROTATION.T, name="circle")]


def separation(model, x0: np.ndarray, x1: np.ndarray, horizon: float) -> np.ndarray:
    """Distance between the trajectories of ``model`` from x0 and x1, on 201 times."""
    starts = np.vstack([x0, x1])
    sol = solve_ivp(lambda _t, y: model.predict(y.reshape(2, 2)).ravel(), (0, horizon),
                    starts.ravel(), t_eval=np.linspace(0, horizon, 201), rtol=1e-9, atol=1e-9)
    assert sol.status == 0
    Y = sol.y.reshape(2, 2, -1)
    return np.linalg.norm(Y[0] - Y[1], axis=0)


@pytest.fixture(scope="module")
def lin_demos():
    return linear_demos()


@pytest.fixture(scope="module")
def lin_cvfp(lin_demos):
    return CVFP(degree=3, tau=0.5, path_degree=3, path_tol=0.001).fit(lin_demos)


def test_degree_one_recovers_a_contracting_linear_field(lin_demos):
    model = CVFP(degree=1, tau=0.5, path_degree=3, path_tol=0.001).fit(lin_demos)
    X = np.random.default_rng(0).uniform(-30, 30, size=(50, 2))
    A_hat = np.linalg.lstsq(X, model.predict(X), rcond=None)[0].T
    np.testing.assert_allclose(A_hat, A_LINEAR, atol=2e-3)
    assert model.fit_info_["certificate"]["verified"] is True


def test_vfp_is_cvfp_without_the_constraint(lin_demos, lin_cvfp):
    """VF-P minimises the same loss; where the constraint is slack the two coincide."""
    vfp = VFP(degree=3, path_degree=3, path_tol=0.001).fit(lin_demos)
    scale = vfp.field_.scale
    loss = QuadraticLoss.from_paths(vfp.field_.basis, [p.scaled(1 / scale) for p in vfp.paths_])
    np.testing.assert_allclose(vfp.field_.coef, loss.least_squares()[0])
    X = np.vstack([d.x for d in lin_demos])
    # A is 1-contracting and tau = 0.5, so the constraint does not bind at the optimum
    np.testing.assert_allclose(lin_cvfp.predict(X), vfp.predict(X), atol=1e-3 * np.abs(X).max())
    assert vfp.fit_info_["loss"] <= lin_cvfp.fit_info_["loss"] * (1 + 1e-6) + 1e-9
    cert = vfp.fit_info_["certificate"]
    assert cert["verified"] is None and cert["applicable"] is False
    assert cert["contracting_along_samples"] is True  # this VF-P happens to contract


def test_fit_info_records_solver_sizes_and_times(lin_cvfp):
    info = lin_cvfp.fit_info_
    json.dumps(info)
    solve = info["solve"]
    assert solve["solver"] == "CLARABEL" and solve["status"] == "optimal"
    assert solve["iterations"] > 0 and solve["setup_s"] >= 0 and solve["solve_s"] > 0
    assert solve["n_psd_blocks"] == 2 * info["n_pieces"] and solve["n_equalities"] > 0
    assert set(info["times"]) == {"setup_s", "solve_s", "certificate_s", "total_s"}
    cert = info["certificate"]
    assert cert["tube_proposition1"]["epsilon"] > 0
    assert cert["tube_empirical"]["radius"] >= cert["tube_proposition1"]["epsilon"]


def test_figure2_circle_vfp_drifts_apart_cvfp_comes_together():
    demos = circle_demo()
    x0, x1 = np.array([1.0, 1.0]), np.array([1.05, 1.05])
    # least squares: a degree-3 field matching the rotation on the circle is not unique
    # (add (|x|^2 - 2) B x); on the fitted path (error 1e-4) that family is ill-determined
    # (condition ~ 1 / path error), and the least-squares pick turns at other speeds off it
    vfp = VFP(degree=3, path_degree=3, path_tol=1e-4).fit(demos)
    assert vfp.fit_info_["solve"]["condition"] > 1e4
    assert vfp.fit_info_["certificate"]["contracting_along_paths"] is False
    d_vfp = separation(vfp, x0, x1, 20.0)
    assert d_vfp[-1] > 10 * d_vfp[0]
    # a rotation is not contracting: CVF-P pays loss for a field that contracts at rate tau
    cvfp = CVFP(degree=3, tau=0.1, path_degree=3, path_tol=1e-4).fit(demos)
    assert cvfp.fit_info_["certificate"]["verified"] is True
    assert cvfp.fit_info_["loss"] > 100 * vfp.fit_info_["loss"]
    d_cvfp = separation(cvfp, x0, x1, 20.0)
    assert d_cvfp[-1] < 0.2 * d_cvfp[0]
    assert np.all(np.diff(d_cvfp) <= 1e-9)  # the distance never grows


def test_a_corrupted_solution_is_rejected(lin_demos, lin_cvfp):
    assert lin_cvfp.certify(lin_demos)["verified"] is True
    field = lin_cvfp.field_
    rng = np.random.default_rng(1)
    noisy = field.with_coef(field.coef * (1 + 0.05 * rng.standard_normal(field.coef.shape)))
    cert = lin_cvfp.certify(lin_demos, field=noisy)
    assert cert["verified"] is False
    assert cert["sos"]["identity_residual_rel"] > 1e-3
    # a Gram matrix pushed off the PSD cone fails too, with the field untouched
    grams = [[Q.copy() for Q in piece] for piece in lin_cvfp.grams_]
    grams[0][0] -= 0.5 * np.eye(len(grams[0][0]))
    cert = lin_cvfp.certify(lin_demos, grams=grams)
    assert cert["verified"] is False and cert["sos"]["gram_min_eig"] < -0.1


@pytest.mark.parametrize("solver", ["CLARABEL", "SCS"])
def test_infeasible_program_raises_fit_failed_with_the_solver_status(lin_demos, solver):
    """With d >= 1, f = -tau x is always feasible; a constant field (d = 0) never contracts."""
    model = CVFP(degree=0, tau=1.0, goal_equilibrium=False, solver=solver)
    with pytest.raises(FitFailed) as err:
        model.fit(lin_demos)
    assert err.value.status == "infeasible"
    assert "infeasible" in err.value.info["solve"]["status"]
    assert err.value.info["solve"]["solver"] == solver


def test_unknown_solver_is_one_clear_config_error(lin_demos):
    with pytest.raises(ConfigError, match=r"'GUROBI_SDP'.*installed: .*CLARABEL.*SCS"):
        CVFP(solver="GUROBI_SDP").fit(lin_demos)
    with pytest.raises(ConfigError, match="metric"):
        CVFP(metric=[[1.0, 2.0], [2.0, 1.0]]).fit(lin_demos)


def test_solvers_and_formulations_agree(lin_demos, lin_cvfp):
    X = np.vstack([d.x for d in lin_demos])
    ref = lin_cvfp.predict(X)
    for kw in ({"formulation": "cvxpy"}, {"solver": "SCS"}):
        other = CVFP(degree=3, tau=0.5, path_degree=3, path_tol=0.001, **kw).fit(lin_demos)
        assert other.fit_info_["solve"]["formulation"] == kw.get("formulation", "direct")
        np.testing.assert_allclose(other.predict(X), ref, atol=1e-3 * np.abs(ref).max())


def test_constant_metric(lin_demos):
    M = np.array([[2.0, 0.5], [0.5, 1.0]])
    model = CVFP(degree=3, tau=0.8, metric=M.tolist(), path_degree=3).fit(lin_demos)
    assert model.fit_info_["certificate"]["verified"] is True
    X = np.vstack([p.dense() for p in model.paths_])
    lam = np.linalg.eigvalsh(contraction_matrices(model.field_.jacobian(X), M, 0.8))
    assert lam.max() <= 1e-6


def test_uniform_scaling_is_undone(lin_demos):
    """Data in other units (x 10) give the same field in those units."""
    big = [Demonstration(d.t, 10 * d.x, 10 * d.xdot, d.name) for d in lin_demos]
    a = CVFP(degree=3, tau=0.5, path_degree=3, path_pieces=6).fit(lin_demos)
    b = CVFP(degree=3, tau=0.5, path_degree=3, path_pieces=6).fit(big)
    X = np.random.default_rng(2).uniform(-30, 30, size=(20, 2))
    np.testing.assert_allclose(b.predict(10 * X), 10 * a.predict(X), rtol=1e-4,
                               atol=1e-4 * np.abs(10 * a.predict(X)).max())


def test_seven_dimensional_degree_two_solves():
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 4.0, 300)
    s = (t / 4.0)[:, None]
    demos = []
    for k in range(2):
        a, b = rng.uniform(-1, 1, 7), rng.uniform(-0.3, 0.3, 7)
        x = a * (1 - s) ** 3 + b * np.sin(np.pi * s) * (1 - s) ** 2
        xdot = (-3 * a * (1 - s) ** 2 + b * (np.pi * np.cos(np.pi * s) * (1 - s) ** 2
                                             - 2 * np.sin(np.pi * s) * (1 - s))) / 4.0
        demos.append(Demonstration(t, x, xdot, name=f"joint{k}"))
    model = CVFP(degree=2, tau=0.1).fit(demos)
    assert model.fit_info_["certificate"]["verified"] is True
    assert model.predict(demos[0].x).shape == (300, 7)


def test_lasa_angle_reaches_the_goal_from_demos_and_grid():
    """Paper settings (degree 5, tau 1, M = I): all 7 starts and the 16 grid starts reach 1 mm."""
    from lfdbench.metrics import grid_starts
    from lfdbench.tasks.lasa import LASA

    task = LASA(shape="Angle").load()
    model = CVFP().fit(task.fit_sets()["main"])
    cert = model.fit_info_["certificate"]
    assert cert["verified"] is True and cert["certified_rate"] >= 0.999
    bound = 1e3 * task.extent_
    for d in task.demos_:
        t = np.arange(0.0, 30 * d.duration, d.dt)
        (traj,) = model.rollout(d.x[:1], t, goal_radius=1.0, bound=bound)
        assert traj.status == "goal", d.name
    d1 = task.demos_[0]
    t = np.arange(0.0, 30 * d1.duration, d1.dt)
    trajs = model.rollout(grid_starts(d1.x, 4), t, goal_radius=1.0, bound=bound)
    assert [tr.status for tr in trajs] == ["goal"] * 16


def test_ridge_picks_smaller_coefficients_among_near_ties():
    from lfdbench.tasks.lasa import LASA

    demos = LASA(shape="Angle").load().fit_sets()["main"]
    plain, ridged = CVFP().fit(demos), CVFP(ridge=1e-6).fit(demos)
    assert ridged.fit_info_["certificate"]["verified"] is True
    assert ridged.fit_info_["coef_max_abs"] < 0.5 * plain.fit_info_["coef_max_abs"]
    assert ridged.fit_info_["loss"] < 1.1 * plain.fit_info_["loss"]


def test_an_iteration_limited_solution_is_kept_only_if_it_certifies():
    """SCS stopped early: without room it falls short of tau and fails; with tau_margin the
    same iteration budget certifies tau, and the record says the solve was inaccurate.
    (SCS's 500th iterate depends on the machine's floating point: a margin of 0.05 sufficed
    on an Intel Xeon, 0.1 on an AMD EPYC; 0.2 leaves room on both.)"""
    from lfdbench.tasks.lasa import LASA

    demos = LASA(shape="Angle").load().fit_sets()["main"]
    short = {"solver": "SCS", "solver_options": {"max_iters": 500}}
    with pytest.raises(FitFailed, match=r"optimal_inaccurate.*certifies rate") as err:
        CVFP(**short).fit(demos)
    assert err.value.status == "solver_inaccurate"
    model = CVFP(**short, tau_margin=0.2).fit(demos)
    cert = model.fit_info_["certificate"]
    assert model.fit_info_["solve"]["status"] == "optimal_inaccurate"
    assert cert["verified"] and cert["certified_rate"] >= 1.0
    assert model.choices()["rate_solved_for"].startswith("(1 + 0.2) tau")


@pytest.mark.parametrize("cls", [VFP, CVFP])
def test_jacobian_is_the_fields_derivative_and_reaches_the_integrator(cls, lin_demos):
    """VF-P and CVF-P hand their polynomial's Jacobian to the stiff fallback (no finite
    differences counted against its budget)."""
    model = cls(degree=3).fit(lin_demos)
    X = np.random.default_rng(5).normal(size=(6, 2)) * 3.0
    h = 1e-6
    fd = np.stack([(model.predict(X + h * e) - model.predict(X - h * e)) / (2 * h)
                   for e in np.eye(2)], axis=2)
    np.testing.assert_allclose(model.jacobian(X), fd, rtol=1e-6, atol=1e-6)
    assert model.jacobian(X[0]).shape == (1, 2, 2)
    with mock.patch("lfdbench.integrate.integrate_field", return_value=[]) as spy:
        model.rollout(X[:1], np.linspace(0.0, 1.0, 5))
    assert spy.call_args.kwargs["jac"] == model.jacobian


def test_write_figures_draws_a_2d_field_only(lin_demos, lin_cvfp, tmp_path):
    (path,) = lin_cvfp.write_figures(lin_demos, tmp_path / "figures")
    assert path == tmp_path / "figures" / "field.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    t = np.linspace(0.0, 3.0, 200)
    x = np.exp(-t)[:, None] * np.array([[10.0, -5.0, 3.0]])
    demos3 = [Demonstration(t, x, -x, name="decay3")]
    assert VFP(degree=2).fit(demos3).write_figures(demos3, tmp_path / "3d") == []


@pytest.mark.parametrize("params, match", [
    ({"degree": -1}, r"\.degree must be an integer >= 0, got -1"),
    ({"tau": 0.0}, r"\.tau must be a number > 0, got 0.0"),
    ({"tau_margin": 1.0}, r"\.tau_margin must be a number >= 0 and < 1, got 1.0"),
    ({"formulation": "sparse"}, r"\.formulation must be one of 'auto', 'direct', 'cvxpy'"),
    ({"path_pieces": 0}, r"\.path_pieces must be None or an integer >= 1, got 0"),
    ({"degree": 0}, r"\.degree must be >= 1 when goal_equilibrium is true"),
    ({"metric": [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]}, r"\.metric must be None or a symmetric"),
])
def test_bad_parameters_are_config_errors_before_any_data(params, match):
    with pytest.raises(ConfigError, match=match):
        CVFP(**params).validate_params()
    with pytest.raises(ConfigError, match=match):
        CVFP(**params).fit(linear_demos(1))


def test_a_metric_of_the_wrong_size_is_caught_in_fit(lin_demos):
    CVFP(metric=np.eye(3).tolist()).validate_params()
    with pytest.raises(ConfigError, match=r"\.metric must be a 2x2 matrix for 2-D demonstrations"):
        CVFP(metric=np.eye(3).tolist()).fit(lin_demos)


def _decay_demos(n_dims: int):
    t = np.linspace(0.0, 2.0, 41)
    x0 = np.linspace(1.0, 0.5, n_dims)
    x = np.exp(-t)[:, None] * x0
    return [Demonstration(t, x, -x, name=f"decay{n_dims}")]


def test_an_oversized_contraction_program_stops_at_once_saying_which_degrees_suit():
    from lfdbench.methods.polyfield.estimator import MAX_SOS_COEFFICIENTS

    # 7-D degree 5: 7 x (792 - 1) coefficients (no constant term), refused before any solve
    with pytest.raises(FitFailed) as err:
        CVFP(degree=5).fit(_decay_demos(7))
    assert err.value.status == "too_large" and err.value.info["n_coefficients"] == 7 * 791
    assert "in 7-D use method.degree<=4" in str(err.value)
    assert 7 * (330 - 1) <= MAX_SOS_COEFFICIENTS < 7 * 791  # degree 4 passes, degree 5 not
    # the same degree in 2-D is small and solves; VF-P (no SOS program) is never refused
    assert CVFP(degree=5, tau=0.5).fit(_decay_demos(2)).fit_info_["n_coefficients"] == 2 * 20
    assert VFP(degree=5).fit(_decay_demos(7)).fit_info_["n_coefficients"] == 7 * 791


#: smooth synthetic reaches to the origin in ``n_dims`` joints, for the subprocess fits below
_REACHES = """
import hashlib, os, sys
import numpy as np
from lfdbench import Demonstration
from lfdbench.errors import FitFailed
from lfdbench.methods.polyfield import CVFP

def reaches(n_dims, n_demos, seed):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 400)
    s = t[:, None] / 4.0
    demos = []
    for _ in range(n_demos):
        a, b = rng.uniform(-1, 1, n_dims), rng.uniform(-0.5, 0.5, n_dims)
        w = rng.uniform(0.5, 1.5, n_dims)
        x = a * (1 - s) ** 3 + b * np.sin(np.pi * w * s) * (1 - s) ** 2
        demos.append(Demonstration(t, x, np.gradient(x, t, axis=0)))
    return demos
"""

_CORE_COUNT_FIT = _REACHES + """
os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:int(sys.argv[1])]))
model = CVFP(degree=3, tau=0.1).fit(reaches(6, 1, 3))
print(hashlib.sha256(model.field_.coef.tobytes()).hexdigest())
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs to compare 1 and 2")
def test_a_fit_is_the_same_whatever_the_number_of_cores():
    # 6-D degree 3 is large enough for Clarabel's threaded PSD work: left at its default
    # (every core), 1 and 2 cores give different coefficients; CVF-P pins one thread
    digests = [subprocess.run([sys.executable, "-c", _CORE_COUNT_FIT, str(n)], check=True,
                              capture_output=True, text=True).stdout.split()[-1] for n in (1, 2)]
    assert digests[0] == digests[1]


_THREADS_FIT = _REACHES + """
model = CVFP(degree=2, tau=0.1, solver="SCS", solver_options={"max_iters": 500}, ridge=1e-6)
try:  # where SCS stops after 500 iterations is what is compared, certified or not
    model.fit(reaches(6, 2, 0))
except FitFailed:
    pass
print(hashlib.sha256(model.field_.coef.tobytes()).hexdigest())
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs for 2 threads")
def test_an_scs_fit_is_the_same_whatever_the_thread_settings():
    # SCS ships its own OpenBLAS, threaded as the environment says: on this 6-D program 1 and
    # 2 threads give other iterates with SkylakeX's and Haswell's kernels alike (and numpy's
    # BLAS threads other rounding in the program),
    # so a fit runs single-threaded whoever calls it
    digests = []
    for n in ("1", "2"):
        env = {**os.environ, "OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n}
        digests.append(subprocess.run([sys.executable, "-c", _THREADS_FIT], check=True, env=env,
                                      capture_output=True, text=True).stdout.split()[-1])
    assert digests[0] == digests[1]
