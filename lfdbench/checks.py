"""Machine checks of the plugin contract (``lfdbench check-method NAME``, ``check-task NAME``).

In the spirit of scikit-learn's ``check_estimator`` / ``parametrize_with_checks``:
each check is one promise of the contract, run on a fresh instance built from
the plugin's defaults (methods on a small synthetic 2-D problem). The test
suite runs one test per (plugin, check) over every registered plugin::

    @pytest.mark.parametrize("name, check", iter_checks("method"), ids=check_id)
    def test_method_contract(name, check):
        check(name)
"""

from __future__ import annotations

import inspect
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from . import registry
from .configs import config_node
from .demos import Demonstration, validate_demos
from .errors import ContractError
from .integrate import Trajectory
from .method import Method, load_model
from .params import satisfies
from .task import EvalResult, MetricSpec, Task


@dataclass
class CheckResult:
    name: str
    passed: bool
    message: str = ""


def synthetic_demos(n_demos: int = 3, n_steps: int = 200) -> list[Demonstration]:
    """Demonstrations of a contracting spiral x' = A x - 0.01 |x|^2 x, ending at the origin.

    Units mimic LASA (tens of mm, a few seconds).
    """
    A = np.array([[-1.0, -2.0], [2.0, -1.0]])
    demos = []
    for k in range(n_demos):
        ang = 2.0 * np.pi * k / n_demos + 0.3
        x0 = 30.0 * np.array([np.cos(ang), np.sin(ang)])
        t = np.linspace(0.0, 4.0, n_steps)
        from scipy.integrate import solve_ivp

        def f(_t, x):
            return A @ x - 0.001 * (x @ x) * x

        sol = solve_ivp(f, (0, t[-1]), x0, t_eval=t, rtol=1e-10, atol=1e-10)
        x = sol.y.T
        x = x - x[-1] * np.linspace(0, 1, n_steps)[:, None] ** 4  # end exactly at the goal
        xdot = np.gradient(x, t, axis=0)
        demos.append(Demonstration(t=t, x=x, xdot=xdot, name=f"synthetic{k + 1}"))
    return demos


class _Context:
    """A fresh start for one check: the plugin class, synthetic data, its own fitted clone."""

    def __init__(self, name: str):
        self.name = name
        self.cls = registry.get_class("method", name)
        self.demos = synthetic_demos()
        self._fitted = None

    def fitted(self) -> Method:
        if self._fitted is None:
            self._fitted = self.cls().fit(self.demos)
        return self._fitted


class _CheckTask(Task):
    """The smallest task: what ``skip(task)`` is asked about."""

    name = "contract_check"
    metrics = (MetricSpec("Error", unit="mm"),)

    @property
    def n_dims(self):
        return 2

    def load(self):
        self.demos_ = synthetic_demos()
        return self

    def fit_sets(self):
        return {"main": self.demos_}

    def evaluate(self, models, *, integrator=None, seed=0):
        return EvalResult(metrics={"Error": 0.0})


def _check_constructor(ctx: _Context) -> str:
    names = ctx.cls._param_names()
    sig = inspect.signature(ctx.cls.__init__)
    missing_default = [n for n in names if sig.parameters[n].default is inspect.Parameter.empty]
    assert not missing_default, f"parameters without defaults: {missing_default}"
    obj = ctx.cls()
    attrs = set(vars(obj))
    assert attrs == set(names), (f"the constructor must only store its parameters; it set "
                                 f"{sorted(attrs - set(names))} and did not set "
                                 f"{sorted(set(names) - attrs)}")
    for n in names:
        assert getattr(obj, n) is sig.parameters[n].default or \
            getattr(obj, n) == sig.parameters[n].default, f"{n} is not stored unchanged"
    return f"{len(names)} parameters stored as given"


def _check_fit_returns_self(ctx: _Context) -> str:
    obj = ctx.cls()
    before = repr(obj.get_params())
    out = obj.fit(ctx.demos)
    assert out is obj, "fit must return self"
    assert repr(obj.get_params()) == before, "fit changed the hyper-parameters"
    learned = [k for k in vars(obj) if k.endswith("_") and not k.startswith("_")]
    assert learned, "no learned attribute ending in '_' after fit"
    ctx._fitted = obj
    return f"learned: {', '.join(sorted(learned))}"


def _check_not_fitted(ctx: _Context) -> str:
    obj = ctx.cls()
    X = np.zeros((3, 2))
    try:
        obj.predict(X)
    except NotImplementedError:
        if ctx.cls.time_indexed:
            return "predict not defined (time-indexed method)"
        raise AssertionError("predict raised NotImplementedError") from None
    except Exception:
        return "predict before fit raises"
    raise AssertionError("predict before fit returned a value instead of raising")


def _check_predict(ctx: _Context) -> str:
    model = ctx.fitted()
    X = np.vstack([d.x[::20] for d in ctx.demos])
    try:
        V = np.asarray(model.predict(X))
    except NotImplementedError:
        assert ctx.cls.time_indexed, "only time-indexed methods may leave predict undefined"
        return "not defined (time-indexed method); rollouts give the velocity"
    assert V.shape == X.shape, f"predict returned shape {V.shape} for input {X.shape}"
    assert V.dtype.kind == "f", f"predict must return real floating-point values, got {V.dtype}"
    assert np.all(np.isfinite(V)), "predict returned non-finite values on training states"
    single = np.vstack([np.asarray(model.predict(X[i:i + 1])) for i in range(len(X))])
    assert np.allclose(single, V, rtol=1e-7, atol=1e-9), \
        "predict on a batch differs from predict row by row"
    return f"(N, 2) -> (N, 2) for N = {len(X)}, batch equals row by row"


def _check_rollout(ctx: _Context) -> str:
    model = ctx.fitted()
    d = ctx.demos[0]
    x0 = np.vstack([d.x[0], d.x[0] + 1.0])
    t = d.t - d.t[0]
    trajs = model.rollout(x0, t, goal_radius=1.0, bound=1e5)
    assert isinstance(trajs, list) and len(trajs) == 2, "rollout must return one Trajectory per start"
    for i, tr in enumerate(trajs):
        assert isinstance(tr, Trajectory), f"rollout returned {type(tr).__name__}, not Trajectory"
        n = len(tr.t)
        assert 1 <= n <= len(t), f"trajectory has {n} samples for {len(t)} requested times"
        assert tr.x.shape == (n, 2) and tr.xdot.shape == (n, 2), "trajectory arrays mis-shaped"
        assert np.allclose(tr.t, t[:n]), "trajectory times are not the requested ones"
        assert np.allclose(tr.x[0], x0[i]), "trajectory does not start at its start"
    return f"statuses {[tr.status for tr in trajs]}"


def _check_compiled_hooks(ctx: _Context) -> str:
    """The optional hooks the integrator trusts (``jacobian``, ``polynomial``,
    ``compiled_field``) compute what ``predict`` does, to rounding."""
    hooks = [h for h in ("jacobian", "polynomial", "compiled_field")
             if callable(getattr(ctx.cls, h, None))]
    if not hooks:
        return "none defined"
    model = ctx.fitted()
    X = np.vstack([d.x[::20] for d in ctx.demos])
    V = np.asarray(model.predict(X), float)
    scale = max(float(np.abs(V).max()), 1e-12)

    def close(a, b, what):
        err = float(np.abs(np.asarray(a, float) - b).max()) / scale
        assert err <= 1e-9, f"{what} differs from predict's by {err:.3g} (relative)"

    J = None
    if "jacobian" in hooks:
        J = np.asarray(model.jacobian(X), float)
        assert J.shape == (len(X), 2, 2), f"jacobian returned shape {J.shape}"
        h = 1e-6 * max(float(np.abs(X).max()), 1.0)
        fd = np.stack([(model.predict(X + h * e) - model.predict(X - h * e)) / (2 * h)
                       for e in np.eye(2)], axis=2)
        err = float(np.abs(J - fd).max()) / max(float(np.abs(fd).max()), 1e-12)
        assert err <= 1e-4, f"jacobian differs from predict's central differences by {err:.3g}"
    if "polynomial" in hooks:
        close(model.polynomial()(X), V, "polynomial()")
    if "compiled_field" in hooks:
        Vc, Jc = model.compiled_field().evaluate(X)
        close(Vc, V, "compiled_field()'s field")
        if J is not None:
            err = float(np.abs(Jc - J).max()) / max(float(np.abs(J).max()), 1e-12)
            assert err <= 1e-9, f"compiled_field()'s Jacobian differs from jacobian's by {err:.3g}"
    return f"{', '.join(hooks)} agree with predict on {len(X)} states"


def _check_save_load(ctx: _Context) -> str:
    model = ctx.fitted()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.pkl"
        model.save(path)
        loaded = load_model(path)
    assert type(loaded) is type(model), "loaded model has another type"
    d = ctx.demos[1]
    if ctx.cls.time_indexed:
        a = model.rollout(d.x[:1], d.t - d.t[0])[0].x
        b = loaded.rollout(d.x[:1], d.t - d.t[0])[0].x
    else:
        a, b = model.predict(d.x), loaded.predict(d.x)
    assert np.array_equal(np.asarray(a), np.asarray(b)), "loaded model predicts differently"
    return "round trip gives identical output"


def _check_skip(ctx: _Context) -> str:
    answer = ctx.cls().skip(_CheckTask().load())
    assert isinstance(answer, tuple) and len(answer) == 2 and isinstance(answer[0], bool), \
        f"skip(task) must return (bool, reason), got {answer!r}"
    return f"skip(task) -> {answer}"


def _check_records(ctx: _Context) -> str:
    model = ctx.fitted()
    json.dumps(model.choices())
    json.dumps(model.fit_info(), default=lambda o: float(o) if np.isscalar(o) else repr(o))
    assert isinstance(model.choices(), dict), "choices() must return a dict"
    return f"{len(model.choices())} recorded choices"


def _check_params_declared(cls, kind: str) -> str:
    """Every parameter has a declared constraint that its default meets, and the
    defaults can be written as the generated config."""
    names = cls._param_names()
    constraints = cls.param_constraints
    missing = [n for n in names if n not in constraints]
    extra = [n for n in constraints if n not in names]
    assert not missing, f"param_constraints has no entry for {missing}"
    assert not extra, f"param_constraints names unknown parameters {extra}"
    defaults = cls.default_params()
    bad = [n for n in names if not satisfies(defaults[n], constraints[n])]
    assert not bad, f"defaults break their own constraints: {bad}"
    try:
        node = config_node(kind, cls)
    except ContractError as exc:
        raise AssertionError(str(exc)) from None
    return f"{len(names)} parameters constrained; config {kind}/{cls.name} has {len(node) - 1} keys"


def _check_method_params(ctx: _Context) -> str:
    return _check_params_declared(ctx.cls, "method")


def _check_describes_itself(ctx: _Context) -> str:
    cls = ctx.cls
    assert isinstance(cls.label(), str) and cls.label(), "display_name must be a non-empty string"
    assert cls.order is None or (isinstance(cls.order, int) and not isinstance(cls.order, bool)), \
        f"order must be an integer or None, got {cls.order!r}"
    assert isinstance(cls.version, str) and cls.version, "version must be a non-empty string"
    return f"{cls.label()!r}, order {cls.order}, version {cls.version}"


def _check_citations(cls) -> str:
    from .citations import citation_problems, short_reference

    problems = citation_problems(cls)
    assert not problems, "citations: " + "; ".join(problems)
    return short_reference(cls) or "no reference declared"


def _check_method_citations(ctx: _Context) -> str:
    return _check_citations(ctx.cls)


METHOD_CHECKS: list[tuple[str, Callable[[_Context], str]]] = [
    ("constructor stores parameters only", _check_constructor),
    ("every parameter is constrained and configurable", _check_method_params),
    ("describes itself (display name, order, version)", _check_describes_itself),
    ("citations are valid BibTeX", _check_method_citations),
    ("predict before fit raises", _check_not_fitted),
    ("fit returns self, learns attributes_", _check_fit_returns_self),
    ("predict is vectorised and finite", _check_predict),
    ("rollout returns one Trajectory per start", _check_rollout),
    ("jacobian, polynomial and compiled_field agree with predict", _check_compiled_hooks),
    ("save / load_model round trip", _check_save_load),
    ("skip(task) answers (bool, reason)", _check_skip),
    ("choices() and fit_info() are JSON", _check_records),
]




# -- tasks --------------------------------------------------------------------------------------
class _FieldToGoal(Method):
    """x' = -x: the field every task can evaluate, fitted to nothing."""

    name = "contract_check_field"
    param_constraints: dict = {}

    def fit(self, demos):
        self.n_dims_ = validate_demos(demos)[0].n_dims
        return self

    def predict(self, X):
        return -np.asarray(X, float)


def _task(name: str) -> Task:
    return registry.make("task", name)


def _check_task_constructor(name: str) -> str:
    cls = registry.get_class("task", name)
    obj = cls()
    names = cls._param_names()
    attrs = set(vars(obj))
    assert attrs == set(names), (f"the constructor must only store its parameters; it set "
                                 f"{sorted(attrs - set(names))} and did not set "
                                 f"{sorted(set(names) - attrs)}")
    return _check_params_declared(cls, "task")


def _check_task_metrics(name: str) -> str:
    cls = registry.get_class("task", name)
    assert cls.metrics and all(isinstance(m, MetricSpec) for m in cls.metrics), \
        "metrics must be a non-empty tuple of MetricSpec"
    names = cls.metric_names()
    assert len(set(names)) == len(names), f"metric names repeat: {names}"
    task = _task(name)
    described = json.loads(json.dumps(task.describe()))
    ref = described.get("reference")
    if ref:
        unknown = {m for col in ref["columns"].values() for m in col} - set(names)
        assert not unknown, f"reference table names undeclared metrics {sorted(unknown)}"
    assert task.task_id.startswith(f"{cls.name}/") and task.task_id.endswith(f"-v{cls.version}"), \
        f"task_id {task.task_id!r} is not '<name>/<variant>-v<version>'"
    return f"{len(names)} metrics with units; id {task.task_id}"


def _check_task_data(name: str) -> str:
    task = _task(name)
    assert task.load() is task, "load() must return self"
    sets = task.fit_sets()
    assert isinstance(sets, dict) and sets, "fit_sets() must return a non-empty dict"
    for set_name, demos in sets.items():
        assert demos and all(isinstance(d, Demonstration) for d in demos), \
            f"fit set {set_name!r} must be a non-empty list of Demonstration"
        validate_demos(demos)
        assert demos[0].n_dims == task.n_dims, f"fit set {set_name!r} is not {task.n_dims}-D"
    json.dumps(task.fingerprint())
    json.dumps(task.protocol())
    return f"fit sets {sorted(sets)}, {task.n_dims}-D"


def _check_task_evaluate(name: str) -> str:
    task = _task(name).load()
    models = {k: _FieldToGoal().fit(d) for k, d in task.fit_sets().items()}
    result = task.evaluate(models, seed=0)
    assert isinstance(result, EvalResult), "evaluate must return an EvalResult"
    declared = set(task.metric_names())
    missing = declared - set(result.metrics) - {"TrainingTime"}
    assert not missing, f"evaluate did not report declared metrics {sorted(missing)}"
    json.dumps(result.details, default=float)
    return f"{len(result.metrics)} metrics for x' = -x"


def _check_task_citations(name: str) -> str:
    return _check_citations(registry.get_class("task", name))


TASK_CHECKS: list[tuple[str, Callable[[str], str]]] = [
    ("constructor stores parameters only; every parameter constrained", _check_task_constructor),
    ("metrics declared with units; describe() is JSON", _check_task_metrics),
    ("citations are valid BibTeX; data_licence a string", _check_task_citations),
    ("load and fit_sets give valid demonstrations", _check_task_data),
    ("evaluate reports every declared metric", _check_task_evaluate),
]


def _run(label: str, fn: Callable[[], str]) -> CheckResult:
    try:
        return CheckResult(label, True, fn())
    except Exception as exc:
        msg = str(exc) if isinstance(exc, AssertionError) else f"{type(exc).__name__}: {exc}"
        return CheckResult(label, False, msg)


def method_check(label: str) -> Callable[[str], str]:
    """The method check called ``label``, as a function of the plugin name (fresh context)."""
    fn = dict(METHOD_CHECKS)[label]
    return lambda name: fn(_Context(name))


def iter_checks(kind: str, names=None) -> Iterator[tuple[str, str, Callable[[str], str]]]:
    """``(plugin name, check label, check)`` for every check of every plugin of ``kind``.

    Each check builds its plugin afresh from the name; use with pytest's parametrize.
    """
    names = list(names) if names is not None else list(registry.loadable(kind))
    checks = [(label, method_check(label)) for label, _ in METHOD_CHECKS] if kind == "method" \
        else TASK_CHECKS
    for name in names:
        for label, fn in checks:
            yield name, label, fn


def check_id(value) -> str:
    """Readable pytest ids for :func:`iter_checks` parameters."""
    return value if isinstance(value, str) else ""


def _check_all(kind: str, name: str) -> list[CheckResult]:
    try:
        registry.get_class(kind, name)
    except Exception as exc:
        return [CheckResult("plugin loads", False, f"{type(exc).__name__}: {exc}")]
    return [_run(label, lambda fn=fn: fn(name)) for _, label, fn in iter_checks(kind, [name])]


def check_method(name: str) -> list[CheckResult]:
    """Run every contract check on method ``name``, each from a fresh instance."""
    return _check_all("method", name)


def check_task(name: str) -> list[CheckResult]:
    """Run every contract check on task ``name``."""
    return _check_all("task", name)


def format_checks(name: str, results: list[CheckResult], kind: str = "method") -> str:
    lines = [f"check-{kind} {name}:"]
    for r in results:
        lines.append(f"  [{'PASS' if r.passed else 'FAIL'}] {r.name}" + (f": {r.message}" if r.message else ""))
    n_fail = sum(not r.passed for r in results)
    lines.append(f"  {len(results) - n_fail} passed, {n_fail} failed")
    return "\n".join(lines)
