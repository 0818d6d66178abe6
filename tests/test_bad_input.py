"""Bad input, tested: malformed demonstrations, extreme units, bad names and values, broken plugins.

Each bad input must end in one clear error that names the problem (or, where
the input is merely unusual, in a correct result); every input tried is
counted by ``fault_census``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lfdbench import Check, Demonstration, Interval, InvalidDemonstrationError, Method, registry, runner
from lfdbench.checks import check_method, synthetic_demos
from lfdbench.errors import ConfigError, LfdBenchError, UnknownPluginError
from lfdbench.tasks.lasa import LASA

from conftest import FAST_TASK
from fault_census import _census_plugin, census, register_plugins, run_cli_many  # noqa: F401

SETTINGS = settings(max_examples=30, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
FIELDS = ("t", "x", "xdot")


def demo_arrays(n_steps: int = 20, n_dims: int = 2):
    t = np.linspace(0.0, 2.0, n_steps)
    x = np.outer(np.exp(-2.0 * t), np.arange(1, n_dims + 1, dtype=float))
    return t, x, np.gradient(x, t, axis=0)


# -- 1. malformed demonstrations (property-based) ----------------------------------------------
@SETTINGS
@given(field=st.sampled_from(FIELDS), value=st.sampled_from([np.nan, np.inf, -np.inf]),
       n_steps=st.integers(2, 30), n_dims=st.integers(1, 4), data=st.data())
def test_non_finite_values_are_named(field, value, n_steps, n_dims, data):
    arrays = dict(zip(FIELDS, demo_arrays(n_steps, n_dims)))
    bad = arrays[field].copy()
    index = tuple(data.draw(st.integers(0, s - 1)) for s in bad.shape)
    bad[index] = value
    arrays[field] = bad
    census.bad_input("NaN or inf in a demonstration")
    where = rf"'d': {field} contains a non-finite value .* at index \({index[0]},"
    with pytest.raises(InvalidDemonstrationError, match=where):
        Demonstration(name="d", **arrays)


@SETTINGS
@given(n_steps=st.integers(3, 30), data=st.data())
def test_non_increasing_or_repeated_times_are_named(n_steps, data):
    t, x, v = demo_arrays(n_steps)
    k = data.draw(st.integers(0, n_steps - 2), label="k")
    t = t.copy()
    t[k + 1] = t[k] - data.draw(st.sampled_from([0.0, 1e-12, 0.5]), label="step back")
    census.bad_input("non-increasing or repeated times")
    with pytest.raises(InvalidDemonstrationError,
                       match=rf"t\[{k + 1}\] = .* does not exceed t\[{k}\]"):
        Demonstration(t, x, v)


@SETTINGS
@given(n_t=st.integers(2, 30), n_x=st.integers(2, 30))
def test_mismatched_time_and_state_lengths(n_t, n_x):
    t, _, _ = demo_arrays(n_t)
    _, x, v = demo_arrays(n_x)
    census.bad_input("mismatched time and state lengths")
    if n_t == n_x:
        assert Demonstration(t, x, v).n_steps == n_t
        return
    with pytest.raises(InvalidDemonstrationError, match=f"{n_t} times but {n_x} states"):
        Demonstration(t, x, v)


@pytest.mark.parametrize("make,match", [
    (lambda t, x, v: (t, x[:, 0], v[:, 0]), r"x must have shape \(n_steps, n_dims\), got \(20,\)"),
    (lambda t, x, v: (t, x[:, :, None], v[:, :, None]), r"x must have shape .* got \(20, 2, 1\)"),
    (lambda t, x, v: (t, np.float64(3.0), v), r"x must have shape .* got \(\)"),
    (lambda t, x, v: (np.stack([t, t]), x, v), r"t must have shape \(n_steps,\), got \(2, 20\)"),
    (lambda t, x, v: (t, x, v.T), r"xdot has shape \(2, 20\) but x has shape \(20, 2\)"),
    (lambda t, x, v: (t[:0], x[:0], v[:0]), "needs at least 2 samples, got 0"),
    (lambda t, x, v: (t[:1], x[:1], v[:1]), "needs at least 2 samples, got 1"),
    (lambda t, x, v: (t, x[:, :0], v[:, :0]), "x has no dimensions"),
    (lambda t, x, v: (t.astype(str).astype(object) + "s", x, v), "t is not numeric"),
    (lambda t, x, v: (t, [[1, 2]] * 19 + [[1]], v), "x is not numeric"),
])
def test_wrong_shapes_and_types_are_named(make, match):
    census.bad_input("wrong shape, dimension or type")
    with pytest.raises(InvalidDemonstrationError, match=match):
        Demonstration(*make(*demo_arrays()), name="d")


@SETTINGS
@given(offset=st.floats(-1e3, 1e3, allow_nan=False), axis=st.integers(0, 1))
def test_demonstrations_must_end_at_the_goal(offset, axis):
    t, x, v = demo_arrays()
    x = x - x[-1]  # ends exactly at the origin
    x[:, axis] += offset
    demo = Demonstration(t, x, v, name="off")
    census.bad_input("demonstration not ending at the goal")
    if abs(offset) <= 1e-6:
        assert validate_goal([demo])
        return
    with pytest.raises(InvalidDemonstrationError, match=r"'off' ends .* from the goal .* must end"):
        validate_goal([demo])


def validate_goal(demos):
    from lfdbench.demos import validate_demos

    return validate_demos(demos, goal=np.zeros(2), goal_tol=1e-6)


def test_demonstration_sets_that_do_not_fit_together():
    from lfdbench.demos import validate_demos

    cases = [([], "no demonstrations given"),
             ([Demonstration(*demo_arrays(n_dims=2)), Demonstration(*demo_arrays(n_dims=3))],
              r"different dimensions \[2, 3\]"),
             ([demo_arrays()], "item 0 is a tuple, not a lfdbench.Demonstration")]
    for demos, match in cases:
        census.bad_input("demonstration set")
        with pytest.raises(InvalidDemonstrationError, match=match):
            validate_demos(demos)


# -- 2. what methods do with unusual but valid data --------------------------------------------
def _scaled(demos, s):
    return [Demonstration(d.t, d.x * s, d.xdot * s, d.name) for d in demos]


@pytest.fixture(scope="module")
def spirals():
    return synthetic_demos()


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(exponent=st.floats(-6, 6))
def test_linear_and_polynomial_fields_are_unit_equivariant(toy_plugin, spirals, exponent):
    """toy_linear (the test plugin) and VF-P give f_s(s x) = s f(x) at any units."""
    from lfdbench_toyplugin.linear import ToyLinear

    from lfdbench.methods.polyfield import VFP

    s = 10.0 ** exponent
    census.bad_input("data in units 10^-6 .. 10^6")
    X = np.vstack([d.x[::25] for d in spirals])
    for cls in (ToyLinear, VFP):
        ref = cls().fit(spirals).predict(X)
        got = cls().fit(_scaled(spirals, s)).predict(X * s) / s
        np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_cvfp_works_and_is_certified_at_extreme_units(spirals, scale):
    from lfdbench.methods.polyfield import CVFP

    census.bad_input(f"CVF-P on data in units x{scale:g}")
    X = np.vstack([d.x[::25] for d in spirals])
    ref = CVFP().fit(spirals)
    model = CVFP().fit(_scaled(spirals, scale))
    assert model.fit_info_["certificate"]["verified"] is True
    np.testing.assert_allclose(model.predict(X * scale) / scale, ref.predict(X),
                               rtol=1e-6, atol=1e-6 * np.abs(ref.predict(X)).max())


def test_demos_off_the_goal_still_fit_and_vfp_keeps_f_at_the_goal_zero(spirals):
    from lfdbench.methods.polyfield import VFP

    census.bad_input("demonstrations ending 5 mm off the goal (method level)")
    off = [Demonstration(d.t, d.x + 5.0, d.xdot, d.name) for d in spirals]
    model = VFP().fit(off)
    assert np.all(np.isfinite(model.predict(off[0].x)))
    np.testing.assert_array_equal(model.predict(np.zeros((1, 2))), 0.0)  # goal_equilibrium


def test_too_short_demonstrations_for_polynomial_paths_get_a_clear_error(spirals):
    from lfdbench.methods.polyfield import VFP

    census.bad_input("3-sample demonstrations for VF-P with cubic path pieces")
    short = [Demonstration(d.t[::90], d.x[::90], d.xdot[::90], d.name) for d in spirals]
    assert short[0].n_steps == 3
    with pytest.raises(LfdBenchError, match="sample"):
        VFP(path_degree=3).fit(short)


# -- 3. unknown names and wrongly typed config values ------------------------------------------
def test_unknown_names_are_config_errors_listing_the_choices():
    census.bad_input("unknown method name")
    with pytest.raises(UnknownPluginError, match=r"unknown method 'nope' \(registered: .*vfp"):
        registry.make("method", "nope")
    census.bad_input("unknown method parameter")
    with pytest.raises(UnknownPluginError, match=r"method 'vfp' has no parameter\(s\) \['degre'\]"):
        registry.make("method", "vfp", {"degre": 3})
    census.bad_input("unknown LASA shape")
    with pytest.raises(ConfigError, match=r"shape must be one of the 30 LASA shapes \(Angle, .*\), "
                                          r"got 'Angel'; did you mean 'Angle'\?"):
        LASA(shape="Angel").load()


LASA_FAST = {"name": "lasa", "shape": "Angle", "horizon_factor": 3, "grid_per_axis": 2}

#: (where, value, message): each must end as a failed record of kind invalid_config
BAD_VALUES = [
    ("method.degree", "abc", r"method.degree must be an integer >= 0, got 'abc'"),
    ("method.degree", 2.5, "method.degree must be an integer"),
    ("method.goal_equilibrium", "yes", "method.goal_equilibrium must be true or false, got 'yes'"),
    ("method.degre", 3, r"has no parameter\(s\) \['degre'\]"),
    ("method.name", "nope", "unknown method 'nope'"),
    ("seed", "x", "seed must be an integer, got 'x'"),
    ("seed", 1.5, "seed must be an integer, got 1.5"),
    ("seed", True, "seed must be an integer, got True"),
    ("integrator.rtol", -1, "integrator.rtol must be a positive number, got -1"),
    ("integrator.method", "Euler", "integrator.method: unknown scipy method 'Euler'"),
    ("integrator.windows", 0, "integrator.windows must be a positive integer"),
    ("task.train", 3, r"task.train must be a non-empty list of demonstration numbers .*, got 3$"),
    ("task.train", [0, 9], r"task.train must be a non-empty list of demonstration numbers 1..7"),
    ("task.test", [5, 5], r"task.test must be .* each at most once, got \[5, 5\]"),
    ("task.goal_radius", "big", "task.goal_radius must be a number"),
    ("task.shape", "Nope", "task.shape must be one of the 30 LASA shapes .*, got 'Nope'"),
    ("task.name", "nope", "unknown task 'nope'"),
]


def _job(where: str, value) -> dict:
    cfg = {"method": {"name": "vfp"}, "task": dict(LASA_FAST), "seed": 0,
           "integrator": {"method": "RK45", "rtol": 1e-6, "atol": 1e-6, "windows": 30},
           "timeout_s": 0, "figures": False}
    node, _, key = where.rpartition(".")
    (cfg[node] if node else cfg)[key] = value
    return cfg


@pytest.mark.parametrize("where,value,message", BAD_VALUES,
                         ids=[f"{w}={v!r}" for w, v, _ in BAD_VALUES])
def test_wrongly_typed_values_end_as_one_clear_recorded_error(tmp_path, where, value, message):
    census.bad_input(f"bad value for {where}")
    rec = runner.run_job(_job(where, value), tmp_path / "job")
    assert rec["status"] == "failed" and rec["failure_kind"] == "invalid_config", rec["error"]
    assert re.search(message, rec["error"]), rec["error"]
    assert "traceback" not in rec and rec["metrics"] == {}


@SETTINGS
@given(seed=st.one_of(st.text(max_size=5), st.floats(allow_nan=True), st.booleans(),
                      st.lists(st.integers(), max_size=2), st.none()))
def test_any_non_integer_seed_is_rejected(tmp_path_factory, seed):
    census.bad_input("non-integer seed (generated)")
    cfg = _job("seed", seed)
    rec = runner.execute_job(cfg, tmp_path_factory.mktemp("seed"))
    assert rec["failure_kind"] == "invalid_config" and "seed must be an integer" in rec["error"]


@pytest.mark.parametrize("where,value,message", [
    ("timeout_s", "soon", "timeout_s must be a number of seconds from 0"),
    ("timeout_s", -5, "timeout_s must be a number of seconds from 0"),
    ("timeout_s", float("inf"), "timeout_s must be a number of seconds from 0"),
    ("timeout_s", 1e300, "timeout_s must be a number of seconds from 0"),
    ("timeout_s", float("nan"), "timeout_s must be a number of seconds from 0"),
    ("force", "maybe", "force must be true or false"),
    ("name", "../../escape", "name must stay inside output_root"),
    ("name", "/abs/path", "name must be a folder name relative to output_root"),
    ("name", "a\nb", "name must not contain control characters"),
])
def test_bad_execution_settings_raise_and_leave_records_alone(tmp_path, where, value, message):
    census.bad_input(f"bad value for {where}")
    job_dir = tmp_path / "job"
    done = runner.run_job(_job("task.shape", "Nope"), job_dir)  # a quick finished record
    before = (job_dir / "run.json").read_bytes()
    with pytest.raises(ConfigError, match=message):
        runner.run_job({**_job("task.shape", "Nope"), where: value}, job_dir)
    assert (job_dir / "run.json").read_bytes() == before and done["status"] == "failed"


# -- 4. plugins that break the contract --------------------------------------------------------
class _Linear(Method):
    """x' = A x by least squares: meets the contract (the control)."""

    version = "0"
    param_constraints = {"ridge": Interval(float, 0, None)}

    def __init__(self, ridge=0.0):
        self.ridge = ridge

    def fit(self, demos):
        X = np.vstack([d.x for d in demos])
        V = np.vstack([d.xdot for d in demos])
        self.A_ = np.linalg.lstsq(X, V, rcond=None)[0].T
        return self

    def predict(self, X):
        self._check_fitted()
        return np.asarray(X, float) @ self.A_.T


class GoodLinear(_Linear):
    pass


class ComputesInInit(_Linear):
    def __init__(self, ridge=0.0):
        self.ridge = ridge
        self.gram_ = np.eye(2) * ridge  # work done in the constructor


class HiddenParameters(_Linear):
    def __init__(self, **params):
        self.__dict__.update(params)


class ParameterWithoutDefault(_Linear):
    def __init__(self, ridge):
        self.ridge = ridge


class FitReturnsNone(_Linear):
    def fit(self, demos):
        super().fit(demos)


class FitChangesParameters(_Linear):
    def fit(self, demos):
        self.ridge = 1.0
        return super().fit(demos)


class NoLearnedAttribute(_Linear):
    def fit(self, demos):
        super().fit(demos)
        self.A = self.__dict__.pop("A_")
        return self

    def predict(self, X):
        return np.asarray(X, float) @ self.A.T


class PredictBeforeFit(_Linear):
    def predict(self, X):
        return np.asarray(X, float) @ getattr(self, "A_", np.zeros((2, 2))).T


class PredictNotVectorised(_Linear):
    def predict(self, X):
        self._check_fitted()
        return self.A_ @ np.asarray(X, float)[0]  # one state only


class PredictCouplesRows(_Linear):
    def predict(self, X):
        self._check_fitted()
        X = np.asarray(X, float)
        return (X - 0.1 * X.mean(axis=0)) @ self.A_.T  # each row depends on the batch


class NonFinitePredict(_Linear):
    def predict(self, X):
        self._check_fitted()
        return np.full(np.shape(X), np.nan)


class RolloutDropsStarts(_Linear):
    def rollout(self, x0, t, **kwargs):
        return super().rollout(np.asarray(x0)[:1], t, **kwargs)


class NotPicklable(_Linear):
    def fit(self, demos):
        super().fit(demos)
        self.transform_ = lambda X: X  # a lambda cannot be pickled
        return self


class ChoicesNotJSON(_Linear):
    def choices(self):
        return {"optimiser": object()}


class SkipWrongAnswer(_Linear):
    def skip(self, task):
        return "no"


class Unconstrained(_Linear):
    param_constraints: dict = {}


class DefaultBreaksConstraint(_Linear):
    def __init__(self, ridge=-1.0):
        self.ridge = ridge


class DefaultNotConfigurable(_Linear):
    param_constraints = {"ridge": [None, Interval(float)], "weights": Check(len, "an array")}

    def __init__(self, ridge=None, weights=np.ones(2)):
        self.ridge = ridge
        self.weights = weights


CONSTRAINED = "every parameter is constrained and configurable"
BROKEN = {
    Unconstrained: (CONSTRAINED, r"param_constraints has no entry for \['ridge'\]", True),
    DefaultBreaksConstraint: (CONSTRAINED, r"defaults break their own constraints: \['ridge'\]", True),
    DefaultNotConfigurable: (CONSTRAINED, r"cannot be written in a config", False),
    # class: (the promise it breaks, message, True if no other check may fail)
    ComputesInInit: ("constructor stores parameters only", r"it set \['gram_'\]", True),
    HiddenParameters: ("constructor stores parameters only", "explicitly", False),
    ParameterWithoutDefault: ("constructor stores parameters only",
                              r"parameters without defaults: \['ridge'\]", False),
    FitReturnsNone: ("fit returns self, learns attributes_", "fit must return self", False),
    FitChangesParameters: ("fit returns self, learns attributes_",
                           "fit changed the hyper-parameters", True),
    NoLearnedAttribute: ("fit returns self, learns attributes_", "no learned attribute", False),
    PredictBeforeFit: ("predict before fit raises", "returned a value instead of raising", True),
    PredictNotVectorised: ("predict is vectorised and finite", r"returned shape \(2,\)", False),
    PredictCouplesRows: ("predict is vectorised and finite", "differs from predict row by row",
                         True),
    NonFinitePredict: ("predict is vectorised and finite", "non-finite", False),
    RolloutDropsStarts: ("rollout returns one Trajectory per start", "one Trajectory per start",
                         True),
    NotPicklable: ("save / load_model round trip", "pickle", True),
    ChoicesNotJSON: ("choices() and fit_info() are JSON", "not JSON serializable", True),
    SkipWrongAnswer: ("skip(task) answers (bool, reason)", "must return \\(bool, reason\\)", True),
}


@pytest.fixture
def inline_methods(monkeypatch):
    classes = {cls.__name__.lower(): cls for cls in [GoodLinear, *BROKEN]}
    register_plugins(monkeypatch, "method", classes)
    return classes


def test_check_method_passes_a_plugin_that_keeps_the_contract(inline_methods):
    failed = {r.name: r.message for r in check_method("goodlinear") if not r.passed}
    assert not failed, failed


@pytest.mark.parametrize("cls", list(BROKEN), ids=lambda c: c.__name__)
def test_check_method_reports_each_broken_promise(inline_methods, cls):
    label, message, alone = BROKEN[cls]
    census.bad_input(f"plugin breaking '{label}'")
    results = {r.name: r for r in check_method(cls.__name__.lower())}
    assert not results[label].passed, f"{cls.__name__} passed '{label}'"
    assert re.search(message, results[label].message), results[label].message
    if alone:
        failed = {name for name, r in results.items() if not r.passed}
        assert failed == {label}


# -- 5. exit codes of the command ---------------------------------------------------------------
BROKEN_PLUGIN_SRC = '''
import numpy as np
from lfdbench import Method


class BrokenInit(Method):
    """Computes in its constructor (breaks the contract)."""

    version = "0"

    def __init__(self, ridge=0.0):
        self.ridge = ridge
        self.gram_ = np.eye(2)

    def fit(self, demos):
        self.A_ = -np.eye(2)
        return self

    def predict(self, X):
        return np.asarray(X, float) @ self.A_.T
'''


def _install_broken_plugin(folder: Path) -> Path:
    """A distribution on disk that registers ``broken_init`` through the entry point group."""
    (folder / "lfdbench_broken_plugin.py").write_text(BROKEN_PLUGIN_SRC)
    info = folder / "lfdbench_broken_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: lfdbench-broken-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[lfdbench.methods]\nbroken_init = lfdbench_broken_plugin:BrokenInit\n")
    return folder


def test_the_command_gives_one_clear_error_and_its_documented_exit_code(toy_plugin, tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    _install_broken_plugin(site)
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ["PYTHONPATH"]])}
    root = f"output_root={tmp_path / 'out'}"
    # (arguments, exit code, stream, text the message must contain)
    cases = [
        (["method=nope"], 1, "stderr", "Could not find 'method/nope'"),
        (["hydra/launcher=nope"], 1, "stderr", "Could not find 'hydra/launcher/nope'"),
        # checked before the job starts (issue #12): one line on stderr, no run folder
        (["method.degree=abc", root, *FAST_TASK], 2, "stderr", "method.degree must be an integer"),
        (["seed=x", root, *FAST_TASK], 2, "stderr", "seed must be an integer, got 'x'"),
        (["timeout_s=soon", root, *FAST_TASK], 2, "stderr",
         "timeout_s must be a number of seconds"),
        (["method=toy_faulty", "method.mode=fitfailed", root, *FAST_TASK], 5, "stdout",
         "deliberately infeasible program"),
        (["method=toy_faulty", "method.mode=raise", root, *FAST_TASK], 1, "stdout",
         "deliberate failure in fit"),
        (["report", str(tmp_path / "no_such_folder")], 2, "stderr", "no such folder"),
        (["check-method"], 2, "stderr", "the following arguments are required: NAME"),
        (["check-method", "toy_linear"], 0, "stdout", "0 failed"),
        (["check-method", "broken_init"], 4, "stdout",
         "[FAIL] constructor stores parameters only: the constructor must only store its "
         "parameters; it set ['gram_']"),
    ]
    results = run_cli_many([args for args, *_ in cases], cwd=tmp_path, env=env)
    for (args, code, stream, text), out in zip(cases, results):
        census.bad_input(f"command line: {args[0]}")
        assert out.returncode == code, (args, out.returncode, out.stdout[-1500:],
                                        out.stderr[-1500:])
        assert text in getattr(out, stream), (args, out.stdout[-1500:], out.stderr[-1500:])
        assert "Traceback" not in out.stdout + out.stderr, args
