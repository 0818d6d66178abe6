"""The rollout engine shared by every field-based method.

``integrate_field`` integrates x' = f(x) for a batch of starts at once
(one vectorised call of ``f`` per solver stage), stepping scipy's solver by
hand and reading the output times from each accepted step's dense output. Each
start stops at the goal ball; a start that leaves the bound or whose velocity
is not finite ends at the last state it reached inside and leaves the batch,
so a diverging rollout ends and never crashes the evaluation (protocol 1.1:
every sample reached before is kept). A start that stalls the explicit solver
(a stiff layer) is integrated from its last accepted state on by implicit BDF,
and its trajectory records it.

A field that describes itself as a polynomial (:class:`Polynomial`, handed over by
a method's optional ``polynomial()`` hook) is integrated, when the solver is RK45,
by a compiled (numba) Dormand-Prince kernel that follows scipy's RK45 step for
step (:mod:`lfdbench._rk45`). A field with compiled functions for itself and its Jacobian
(:class:`CompiledField`: a polynomial's own, or a method's ``compiled_field()`` hook) has
its stiff fallback run by a compiled port of scipy's BDF (:mod:`lfdbench._bdf`).
``LFDBENCH_COMPILED_RK45=0`` (or :func:`use_engine`) keeps every rollout on scipy.
"""

from __future__ import annotations

import functools
import math
import os
from collections import Counter
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, OdeSolver, Radau
from scipy.sparse import block_diag, bsr_matrix

from .errors import ConfigError

#: statuses a trajectory can end with
STATUSES = ("horizon", "goal", "diverged", "nonfinite", "solver_failed")
#: what integrates a start once the adaptive solver stalls on it
FALLBACKS = ("bdf", "radau", "none")
#: the engines a rollout can run on: scipy's solvers stepped in Python, or the compiled ones
ENGINES = ("scipy", "compiled")
#: rollouts (``integrate_field`` calls) per engine of their explicit solve in this process, and
#: ``fallback_compiled`` / ``fallback_scipy``: calls in which the stiff fallback ran, on the
#: compiled BDF or on scipy; the runner records a job's evaluation counts in its record
#: (``integrator.engines``, outside the hash)
ENGINE_COUNTS: Counter = Counter()


@dataclass(frozen=True)
class CompiledField:
    """A field and its Jacobian as compiled functions, for the integrator's compiled RK45 and
    BDF.

    What a method's optional ``compiled_field()`` hook returns (a :class:`Polynomial` makes
    its own, :meth:`Polynomial.compiled_field`). The two functions are numba cfuncs of the
    signatures :func:`lfdbench.compiled.field_signatures` (made with
    :func:`lfdbench.compiled.cfunc`): ``field(X, floats, ints, out)`` writes the velocities
    at the states ``X`` (k, n_dims) into ``out`` (k, n_dims), ``jacobian(X, floats, ints,
    out)`` the Jacobians into ``out`` (k, n_dims, n_dims); the fitted numbers they need come
    packed in ``floats`` and ``ints``. They must compute the method's ``predict`` and
    ``jacobian`` (to rounding).

    Attributes
    ----------
    field, jacobian : numba cfunc
    floats : ndarray of float64, shape (n_floats,)
    ints : ndarray of int64, shape (n_ints,)
    """

    field: object
    jacobian: object
    floats: np.ndarray
    ints: np.ndarray

    def __post_init__(self):
        for key in ("field", "jacobian"):
            if not hasattr(getattr(self, key), "address"):
                raise TypeError(f"CompiledField.{key} must be a numba cfunc (lfdbench.compiled."
                                f"cfunc), got {type(getattr(self, key)).__name__}")
        # the kernels take exactly these array types
        object.__setattr__(self, "floats", np.array(self.floats, dtype=np.float64, order="C"))
        object.__setattr__(self, "ints", np.array(self.ints, dtype=np.int64, order="C"))

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The field and its Jacobian at states ``X`` (n_points, n_dims), as the kernels see
        them: ``(velocities (n_points, n_dims), Jacobians (n_points, n_dims, n_dims))``."""
        from . import _rk45

        X = np.array(X, dtype=np.float64, order="C", ndmin=2)
        return _rk45.evaluate_compiled(self.field, self.jacobian, self.floats, self.ints, X)


@dataclass(frozen=True)
class Polynomial:
    """A polynomial field ``f(x) = output_scale * C^T z(x / input_scale)``.

    ``z_k(u) = prod_j u_j ** exponents[k, j]``. What a method's optional
    ``polynomial()`` hook returns so that the integrator can run it compiled.

    Attributes
    ----------
    exponents : ndarray of int, shape (n_terms, n_dims)
    coef : ndarray, shape (n_terms, n_dims)
        ``C``: velocity component ``a`` is ``output_scale * sum_k coef[k, a] z_k``.
    input_scale, output_scale : float
    """

    exponents: np.ndarray
    coef: np.ndarray
    input_scale: float = 1.0
    output_scale: float = 1.0

    def __post_init__(self):
        E = np.asarray(self.exponents)
        C = np.asarray(self.coef, dtype=float)
        if E.ndim != 2 or E.shape[0] < 1 or E.shape[1] < 1:
            raise ValueError(f"Polynomial.exponents must have shape (n_terms, n_dims), got {E.shape}")
        if not np.issubdtype(E.dtype, np.integer) or (E < 0).any():
            raise ValueError("Polynomial.exponents must be non-negative integers")
        if C.shape != E.shape:
            raise ValueError(f"Polynomial.coef must have shape {E.shape} (n_terms, n_dims) like "
                             f"the exponents, got {C.shape}")
        for key in ("input_scale", "output_scale"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or \
                    not (math.isfinite(v) and v > 0):
                raise ValueError(f"Polynomial.{key} must be a positive finite number, got {v!r}")
        # own, writable, contiguous copies: the compiled kernel is specialised on exactly
        # these array types (a read-only array would make numba compile another variant)
        object.__setattr__(self, "exponents", np.array(E, dtype=np.int64, order="C"))
        object.__setattr__(self, "coef", np.array(C, dtype=float, order="C"))
        object.__setattr__(self, "input_scale", float(self.input_scale))
        object.__setattr__(self, "output_scale", float(self.output_scale))

    @property
    def n_dims(self) -> int:
        return self.exponents.shape[1]

    @property
    def degree(self) -> int:
        return int(self.exponents.sum(axis=1).max())

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Velocities ``(n_points, n_dims)`` at states ``(n_points, n_dims)`` (numpy)."""
        U = np.asarray(X, float) / self.input_scale
        Z = np.prod(U[:, None, :] ** self.exponents[None], axis=2)
        return self.output_scale * (Z @ self.coef)

    def compiled_field(self) -> "CompiledField":
        """This polynomial and its Jacobian as a :class:`CompiledField` (compiled kernels of
        :mod:`lfdbench._rk45`; numba is imported and the kernels loaded on the first call)."""
        from . import _rk45

        return CompiledField(_rk45.polynomial_field(), _rk45.polynomial_jacobian(),
                             *_rk45.pack_polynomial(self.exponents, self.coef, self.input_scale,
                                                    self.output_scale))


_ENGINE_OVERRIDE: list = []


def compiled_engine_enabled() -> bool:
    """Whether a polynomial field runs on the compiled RK45: not when ``use_engine("scipy")``
    is in force or ``LFDBENCH_COMPILED_RK45=0`` (or ``off``, ``false``, ``no``, in any case,
    spaces around ignored; any other value, or none, leaves it on)."""
    if _ENGINE_OVERRIDE:
        return _ENGINE_OVERRIDE[-1] == "compiled"
    return os.environ.get("LFDBENCH_COMPILED_RK45", "1").strip().lower() not in (
        "0", "off", "false", "no")


@contextmanager
def use_engine(engine: str):
    """Run the rollouts inside on ``engine`` (``"scipy"`` or ``"compiled"``: the latter only
    for polynomial fields with RK45; others stay on scipy)."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    _ENGINE_OVERRIDE.append(engine)
    try:
        yield
    finally:
        _ENGINE_OVERRIDE.pop()


def warm_up_compiled() -> float:
    """Load (or, on a cold cache, compile) the compiled RK45 and BDF kernels in this process,
    so that no timed rollout pays for it; returns the seconds taken (0 if already loaded)."""
    from . import _bdf, _rk45

    return _rk45.warm_up() + _bdf.warm_up()


@dataclass(frozen=True)
class IntegratorSettings:
    """Settings of the harness integrator (recorded in every run record).

    The default is scipy's adaptive Runge-Kutta 4(5) (Dormand-Prince), tighter
    than the paper's reference evaluation (rtol 1e-2, atol 1e-4); see
    ``benchmarks/integrator_accuracy.py`` for the effect on the Angle numbers.
    """

    method: str = "RK45"
    rtol: float = 1e-6
    atol: float = 1e-6
    #: number of windows the horizon is split into: the unit of the evaluation budgets below
    #: (finished starts leave the batch at once, and no window's samples are ever dropped)
    windows: int = 30
    #: field evaluations one window may take before the explicit solver counts as stalled on
    #: a start (a stiff or blowing-up field can otherwise need millions); the start then goes
    #: to the fallback
    max_evals: int = 2000
    #: what to do with a start whose adaptive solve stalls or fails: ``"bdf"`` integrates it
    #: from its last accepted state on by scipy's implicit BDF (``"radau"``: Radau IIA) at the
    #: tolerances times ``fallback_tol_factor`` (a stiff layer, such as the thin region where
    #: a corrected field turns, is what stalls an explicit solver), recorded in the
    #: trajectory; ``"none"`` stops it there as ``solver_failed``
    fallback: str = "bdf"
    #: field evaluations a window may take in the fallback before the start is stopped as
    #: ``solver_failed`` (at the last state the fallback reached)
    fallback_max_evals: int = 10000
    #: the fallback runs at ``rtol`` and ``atol`` times this factor. BDF's error control is
    #: loose in the fast transients that stall the explicit solver: on VF-P Angle demo 5
    #: (speeds ~1e6 mm/s) BDF at 1e-6 lags the tight solution by 4.7 mm (1.4 %) on one
    #: sample, at 1e-9 by 0.008 mm (error ~ tolerance, so not a handover effect)
    fallback_tol_factor: float = 1e-3

    def __post_init__(self):
        if self.method not in ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA"):
            raise ConfigError(f"integrator.method: unknown scipy method {self.method!r}")
        for key in ("rtol", "atol", "fallback_tol_factor"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"integrator.{key} must be a positive number, got {v!r}")
        if self.fallback not in FALLBACKS:
            raise ConfigError(f"integrator.fallback must be one of {FALLBACKS}, got {self.fallback!r}")
        for key in ("windows", "max_evals", "fallback_max_evals"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"integrator.{key} must be a positive integer, got {v!r}")

    def as_dict(self) -> dict:
        return {"library": "scipy.integrate (OdeSolver, stepped by lfdbench)", **asdict(self)}


@dataclass
class Trajectory:
    """One rollout.

    Attributes
    ----------
    t : ndarray, shape (n_steps,)
        Output times actually reached (truncated at the goal or where the rollout
        stopped: every output time up to the last state reached is kept).
    x : ndarray, shape (n_steps, n_dims)
    xdot : ndarray, shape (n_steps, n_dims)
        The velocity the method produced at each sample (``f(x)`` for a field).
    status : str
        One of ``"horizon"`` (ran the whole horizon outside the goal ball),
        ``"goal"`` (entered the goal ball and stopped), ``"diverged"`` (left the
        bound), ``"nonfinite"`` (f returned NaN or inf), ``"solver_failed"``.
    t_goal : float or None
        First output time within the goal ball.
    message : str
    info : dict
        For a stopped rollout (``failed``), ``t_end`` and ``x_end``: the time and state
        of the last state the integrator reached inside the bound (possibly between
        output times), and ``samples_kept``; for one the stiff fallback integrated,
        ``fallback_windows`` and ``fallback_from_t``.
    engine : str
        What integrated it: ``"scipy"`` or ``"compiled"`` (the compiled RK45, see
        :func:`integrate_field`).
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    status: str
    t_goal: float | None = None
    message: str = ""
    info: dict = field(default_factory=dict)
    engine: str = "scipy"

    @property
    def reached_goal(self) -> bool:
        return self.status == "goal"

    @property
    def failed(self) -> bool:
        return self.status in ("diverged", "nonfinite", "solver_failed")


def finalize_trajectory(t: np.ndarray, x: np.ndarray, xdot: np.ndarray, *, goal=None,
                        goal_radius: float | None = None, bound: float | None = None,
                        status: str = "horizon", message: str = "") -> Trajectory:
    """Apply the goal-ball stop and the divergence bound to a sampled path.

    Time-indexed methods (DMP) produce whole paths themselves; this gives them
    the same stopping rules as the integrator.

    Parameters
    ----------
    t : ndarray, shape (n_steps,)
    x, xdot : ndarray, shape (n_steps, n_dims)
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    xdot = np.asarray(xdot, float)
    goal = np.zeros(x.shape[1]) if goal is None else np.asarray(goal, float)
    finite = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(xdot), axis=1)
    dist = np.linalg.norm(x - goal, axis=1)
    bad = ~finite
    if bound is not None:
        bad |= ~(np.linalg.norm(x, axis=1) <= bound)
    k_bad = int(np.argmax(bad)) if bad.any() else len(t)
    k_goal = len(t)
    if goal_radius is not None:
        inside = dist[:k_bad] <= goal_radius
        if inside.any():
            k_goal = int(np.argmax(inside))
    if k_goal < len(t) and k_goal <= k_bad:
        return Trajectory(t[:k_goal + 1], x[:k_goal + 1], xdot[:k_goal + 1], "goal",
                          float(t[k_goal] - t[0]), message)
    if k_bad < len(t):
        kind = "nonfinite" if not finite[k_bad] else "diverged"
        keep = max(k_bad, 1)  # keep the last good sample (at least the start)
        msg = message or (f"velocity or state not finite at t={t[k_bad]:.4g}" if kind == "nonfinite"
                          else f"|x| exceeded the bound {bound:.4g} at t={t[k_bad]:.4g}")
        return Trajectory(t[:keep], x[:keep], xdot[:keep], kind, None, msg)
    return Trajectory(t, x, xdot, status, None, message)


def integrate_field(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, t: np.ndarray, *,
                    goal=None, goal_radius: float | None = None, bound: float | None = None,
                    settings: IntegratorSettings | None = None,
                    jac: Callable[[np.ndarray], np.ndarray] | None = None,
                    polynomial: Polynomial | None = None,
                    compiled_field: "CompiledField | None" = None) -> list[Trajectory]:
    """Integrate x' = f(x) from a batch of starts.

    The solver is stepped by hand (scipy's ``OdeSolver`` interface) on the whole
    batch, one vectorised call of ``f`` per stage; after every accepted step the
    output times inside it are read from the step's dense output. A start that
    reaches the goal ball, leaves the bound or meets a non-finite velocity ends
    there and leaves the batch: every sample it reached before is kept (protocol
    1.1: a failed step or window discards nothing already integrated). A start on
    which the explicit solver stalls or fails goes on from its last accepted
    state by the implicit fallback; if that gives up too, the start ends at the
    last state the fallback reached, as ``"solver_failed"``.

    Parameters
    ----------
    f : callable
        Maps states, shape (n_points, n_dims), to velocities of the same shape.
    x0 : ndarray, shape (n_starts, n_dims)
    t : ndarray, shape (n_steps,)
        Strictly increasing output times; integration starts at ``t[0]``.
    goal : ndarray, shape (n_dims,), optional
        Goal point (default the origin).
    goal_radius : float, optional
        Each start stops at the first output time within this distance of the goal.
    bound : float, optional
        A start whose norm exceeds it is stopped and marked ``"diverged"``.
    settings : IntegratorSettings, optional
    jac : callable, optional
        Maps states, shape (n_points, n_dims), to the Jacobians of ``f`` there, shape
        (n_points, n_dims, n_dims). The implicit solvers (BDF, Radau) then use it instead of
        finite differences of ``f`` (whose evaluations count toward the budgets; the
        Jacobian's do not). Without it, nothing changes.
    polynomial : Polynomial, optional
        ``f`` as a polynomial. With the RK45 solver (and the compiled engine not turned
        off, :func:`compiled_engine_enabled`) the explicit solve then runs compiled: the
        same algorithm as scipy's RK45 (tableau, error norm, step-size control, initial
        step, dense output, the windows and their budgets), so the trajectories agree
        with the scipy path's to rounding. A start that stalls the compiled RK45 (more than
        ``max_evals`` evaluations in a window) or whose step size underflows goes to the
        stiff fallback, as on scipy.
        ``f`` (the same field) gives the returned velocities either way. With the default
        BDF fallback, the polynomial's :meth:`Polynomial.compiled_field` also runs the
        fallback compiled.
    compiled_field : CompiledField, optional
        ``f`` and its Jacobian as compiled functions (a method's optional
        ``compiled_field()`` hook). With the compiled engine on, the explicit RK45 then runs
        compiled (as for ``polynomial``), and with the BDF fallback (the default) the starts
        that stall it are integrated by a compiled BDF (:mod:`lfdbench._bdf`, scipy's BDF
        algorithm) instead of scipy's.

    Returns
    -------
    list of Trajectory, one per start, in order. A start that stopped early
    (``failed``) has ``info["t_end"]`` and ``info["x_end"]``: the time (relative to
    ``t[0]``) and state of the last state the integrator reached inside the bound,
    which may lie between output times (the samples themselves are all at output
    times).
    """
    settings = settings or IntegratorSettings()
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("rollout times must be a strictly increasing array of at least 2 samples")
    n_starts, n_dims = x0.shape
    goal = np.zeros(n_dims) if goal is None else np.asarray(goal, float)
    if polynomial is not None:
        if not isinstance(polynomial, Polynomial):
            raise TypeError(f"polynomial must be an lfdbench.integrate.Polynomial, got "
                            f"{type(polynomial).__name__}")
        if polynomial.n_dims != n_dims:
            raise ValueError(f"the polynomial field has {polynomial.n_dims} dimensions, the "
                             f"starts {n_dims}")
    if compiled_field is not None and not isinstance(compiled_field, CompiledField):
        raise TypeError(f"compiled_field must be an lfdbench.integrate.CompiledField, got "
                        f"{type(compiled_field).__name__}")
    edges = np.unique(np.linspace(0, len(t) - 1, settings.windows + 1).round().astype(int))
    bound = math.inf if bound is None else float(bound)
    # the compiled field, built only when a kernel needs it (a polynomial's on first use, once)
    compiled_of = None
    if compiled_engine_enabled():
        if compiled_field is not None:
            compiled_of = lambda: compiled_field  # noqa: E731
        elif polynomial is not None:
            compiled_of = functools.cache(polynomial.compiled_field)
    explicit = compiled_of() if compiled_of is not None and settings.method == "RK45" else None
    stiff_field = compiled_of if settings.fallback == "bdf" else None
    st = _new_state(t, x0, goal, goal_radius, bound)
    stiff_from, fallbacks, fallback_engine = _run_windows(f, st, edges, settings, jac, explicit,
                                                          stiff_field)
    engine = "scipy" if explicit is None else "compiled"
    ENGINE_COUNTS[engine] += 1
    if fallback_engine is not None:
        ENGINE_COUNTS[f"fallback_{fallback_engine}"] += 1
    fb_method = {"bdf": "BDF", "radau": "Radau"}.get(settings.fallback)
    fb_tol = settings.fallback_tol_factor

    out = []
    for i in range(n_starts):
        k = int(st.n_kept[i])
        xi = st.xs[i, :k]
        with np.errstate(all="ignore"):
            vi = np.asarray(f(xi), float).reshape(k, n_dims) if k else np.empty((0, n_dims))
        t_goal = float(t[k - 1] - t[0]) if st.status[i] == "goal" else None
        info, msg = {}, st.messages[i]
        if st.status[i] in ("diverged", "nonfinite", "solver_failed"):
            info["t_end"] = float(st.t_end[i] - t[0])
            info["x_end"] = [float(v) for v in st.x_end[i]]
            info["samples_kept"] = k
        if fallbacks[i]:
            info["fallback_windows"] = int(fallbacks[i])
            info["fallback_from_t"] = float(stiff_from[i] - t[0])
            note = (f"{settings.method} stalled at t={stiff_from[i] - t[0]:.4g}; integrated from "
                    f"there by {fb_method} (implicit, tolerances x{fb_tol:g}; "
                    f"{fallbacks[i]} window(s))")
            msg = f"{msg}; {note}" if msg else note
        out.append(Trajectory(t[:k].copy(), xi.copy(), vi, str(st.status[i]), t_goal, msg, info,
                              engine))
    return out


def _msg_velocity_not_finite(t_old, t_new):
    return f"velocity not finite between t={t_old:.6g} and t={t_new:.6g}"


def _msg_left_bound(bound, t_bad):
    return f"|x| exceeded the bound {bound:.4g} by t={t_bad:.6g}"


def _msg_state_not_finite(t_bad):
    return f"state not finite by t={t_bad:.6g}"


def _msg_stalled(budget, t0, t1):
    return (f"integration stalled: more than {budget} field evaluations between "
            f"t={t0:.4g} and t={t1:.4g} (stiff or blowing-up field)")


def _new_state(t, x0, goal, goal_radius, bound) -> "_State":
    st = _State(t, len(x0), x0.shape[1], goal, goal_radius, bound)
    st.xs[:, 0] = x0
    st.x_end[:] = x0
    for i in range(len(x0)):
        st.check_start(i)
    return st


def _run_windows(f, st, edges, settings, jac, explicit, stiff_field):
    """The windows of :func:`integrate_field`: the explicit solve of the batch, window by
    window, then the stiff fallback, window by window, for the starts that stalled it.

    The starts do not interact (a batch shares step sizes, not states), so running every
    window's explicit solve before any fallback gives each start what the interleaved order
    (a window's explicit solve, then its fallback) gives it: the batches are the same. That
    lets the compiled RK45 march through all windows in one call.

    ``explicit``: the field as a :class:`CompiledField` for the compiled RK45, or None
    (scipy's ``settings.method``); ``stiff_field``: a function returning the
    :class:`CompiledField` for the compiled BDF, or None (scipy's fallback solver).
    Returns ``(stiff_from, fallbacks, fallback_engine)``: from when each start went to the
    fallback, in how many windows, and on what (``None``: no fallback ran).
    """
    t = st.t
    n_starts = len(st.active)
    n_windows = len(edges) - 1
    fb_method = {"bdf": "BDF", "radau": "Radau"}.get(settings.fallback)
    # A start whose adaptive solve stalls once stays with the stiff fallback for the rest of its
    # horizon: a stiff field stalls the explicit solver again in every later window, and
    # detecting that costs max_evals evaluations each time.
    stiff = np.zeros(n_starts, bool)
    stiff_from = np.full(n_starts, np.nan)
    stiff_window = np.full(n_starts, n_windows)
    handovers = [[] for _ in range(n_windows)]  # per window: (start, t, state) where it stalled
    fallbacks = np.zeros(n_starts, int)  # windows integrated (partly) by the stiff fallback
    ends = _KernelEnds(n_starts)

    def stalled(w, i, t_at, y_at, msg):
        if fb_method is None:
            st.stop(i, "solver_failed", t_at, y_at, msg)
        else:
            stiff[i], stiff_from[i], stiff_window[i] = True, t_at, w
            handovers[w].append((i, t_at, y_at))

    if explicit is not None:
        _explicit_compiled(explicit, st, edges, settings, stiff, stalled, ends)
    else:
        march = _scipy_march(f, st, settings.method, settings.max_evals, settings.rtol,
                             settings.atol, jac)
        for w, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            rows = np.flatnonzero(st.active & ~stiff)
            for i, t_at, y_at, msg in _run_group(march, rows, t[a], st.xs[rows, a], b):
                stalled(w, i, t_at, y_at, msg)
    engine = None
    if stiff.any():
        rtol = settings.rtol * settings.fallback_tol_factor
        atol = settings.atol * settings.fallback_tol_factor
        if stiff_field is not None and fb_method == "BDF":
            engine = "compiled"
            march = _compiled_bdf_march(stiff_field(), st, settings.fallback_max_evals, rtol, atol,
                                        ends)
        else:
            engine = "scipy"
            march = _scipy_march(f, st, fb_method, settings.fallback_max_evals, rtol, atol, jac)
        for w, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            # the starts that stalled in this window go on from their own last accepted state,
            # those that stalled before together from the window's start
            jobs = [([i], t_at, y_at[None]) for i, t_at, y_at in handovers[w]]
            old = np.flatnonzero(st.active & (stiff_window < w))
            if old.size:
                jobs.append((old, t[a], st.xs[old, a]))
            for rows, t0, y0 in jobs:
                fallbacks[rows] += 1
                for i, t_at, y_at, msg in _run_group(march, np.asarray(rows), t0, y0, b):
                    st.stop(i, "solver_failed", t_at, y_at,
                            f"{msg} ({fb_method}, after the adaptive {settings.method} stalled)")
    ends.apply(st)
    return stiff_from, fallbacks, engine


class _KernelEnds:
    """How the starts a compiled kernel ended did so (``_rk45.END_*`` codes and the times
    their messages name), turned into ``_State`` statuses and messages at the end."""

    def __init__(self, n_starts):
        self.codes = np.zeros(n_starts, np.int64)
        self.times = np.zeros((n_starts, 2))

    def apply(self, st: "_State"):
        if not self.codes.any():
            return
        from . import _rk45

        enders = {_rk45.END_DIVERGED: "diverged", _rk45.END_NONFINITE_STATE: "nonfinite",
                  _rk45.END_NONFINITE_VELOCITY: "nonfinite"}
        for i in np.flatnonzero(self.codes):
            code, times = self.codes[i], self.times[i]
            if code == _rk45.END_GOAL:
                st.status[i] = "goal"
                continue
            st.status[i] = enders[code]
            st.messages[i] = (
                _msg_velocity_not_finite(*times) if code == _rk45.END_NONFINITE_VELOCITY
                else _msg_left_bound(st.bound, times[0]) if code == _rk45.END_DIVERGED
                else _msg_state_not_finite(times[0]))


def _kernel_gave_up(code, budget, t0, t1) -> str:
    """The message of a compiled march that gave up (``_rk45.GAVE_UP_*``), as scipy's path
    words it."""
    from . import _rk45

    if code == _rk45.GAVE_UP_STALLED:
        return _msg_stalled(budget, t0, t1)
    return f"solver failed: {OdeSolver.TOO_SMALL_STEP}"


def _kernel_state(st: "_State"):
    """The ``_State`` arrays a compiled march writes into, in the layout it takes."""
    return (np.array(st.t, dtype=float), np.array(st.goal, dtype=float),
            -1.0 if st.goal_radius is None else float(st.goal_radius), float(st.bound),
            st.xs, st.n_kept, st.active, st.t_end, st.x_end)


def _kernel_march(run, field_args, st: "_State", budget, rtol, atol, ends: _KernelEnds):
    """A march (see :func:`_run_group`) on a compiled kernel: ``run`` is :func:`_rk45.run_march`
    or :func:`_bdf.run`, ``field_args`` the compiled field's arguments it takes first (both
    answer with ``_rk45``'s ``GAVE_UP_*`` codes)."""
    from . import _rk45

    tt, goal, goal_radius, bound, *arrays = _kernel_state(st)
    budget, rtol, atol = int(budget), float(rtol), float(atol)

    def march(rows, t0, y0, b):
        code, n_left, rows_left, t_at, Y_at = run(
            *field_args, tt, int(b), np.asarray(rows, np.int64), float(t0),
            np.ascontiguousarray(y0, dtype=float), budget, rtol, atol, goal, goal_radius, bound,
            *arrays, ends.codes, ends.times)
        if code == _rk45.GAVE_UP_NONE:
            return None
        return rows_left[:n_left], t_at, Y_at[:n_left], _kernel_gave_up(code, budget, t0, tt[b])
    return march


def _explicit_compiled(field: "CompiledField", st: "_State", edges, settings, stiff, stalled,
                       ends: _KernelEnds):
    """Every window's explicit solve on the compiled RK45 (:mod:`lfdbench._rk45`): one call
    marches the batch through the windows until it gives up in one; there, as
    :func:`_run_group` does, each start still going is retried alone, and those that give up
    alone are handed to ``stalled(window, start, t, state, message)``."""
    from . import _rk45

    tt, goal, goal_radius, bound, *arrays = _kernel_state(st)
    budget, rtol, atol = int(settings.max_evals), float(settings.rtol), float(settings.atol)
    field_args = (field.field, field.floats, field.ints)
    march = _kernel_march(_rk45.run_march, field_args, st, budget, rtol, atol, ends)
    edges = np.asarray(edges, np.int64)
    w = 0
    while w < len(edges) - 1:
        w, code, n_left, rows_left, t_at, Y_at = _rk45.run_windows(
            *field_args, tt, edges, w, stiff, budget, rtol, atol, goal, goal_radius, bound,
            *arrays, ends.codes, ends.times)
        if code == _rk45.GAVE_UP_NONE:
            break
        b = edges[w + 1]
        gave_up = (rows_left[:n_left], t_at, Y_at[:n_left],
                   _kernel_gave_up(code, budget, tt[edges[w]], tt[b]))
        for i, t_i, y_i, msg in _retry_alone(march, gave_up, b):
            stalled(w, i, t_i, y_i, msg)
        w += 1


def _compiled_bdf_march(field: "CompiledField", st: "_State", budget, rtol, atol,
                        ends: _KernelEnds):
    """A march (see :func:`_run_group`) on the compiled BDF (:mod:`lfdbench._bdf`)."""
    from . import _bdf

    return _kernel_march(_bdf.run, (field.field, field.jacobian, field.floats, field.ints), st,
                         budget, rtol, atol, ends)


def _scipy_march(f, st, method, budget, rtol, atol, jac):
    """A march (see :func:`_run_group`) on scipy's ``method``, stepped by :func:`_march`."""
    def march(rows, t0, y0, b):
        return _march(f, st, rows, t0, y0, b, method, budget, rtol, atol, jac)
    return march


class _State:
    """Samples and end records of every start of one ``integrate_field`` call."""

    def __init__(self, t, n_starts, n_dims, goal, goal_radius, bound):
        self.t, self.goal, self.goal_radius, self.bound = t, goal, goal_radius, bound
        self.xs = np.full((n_starts, len(t), n_dims), np.nan)
        self.n_kept = np.ones(n_starts, int)  # samples 0..n_kept-1 are valid
        self.status = np.array(["horizon"] * n_starts, dtype=object)
        self.messages = [""] * n_starts
        self.active = np.ones(n_starts, bool)
        self.t_end = np.full(n_starts, t[0])
        self.x_end = np.full((n_starts, n_dims), np.nan)

    def stop(self, i, status, t_at, y_at, message):
        self.status[i], self.messages[i], self.active[i] = status, message, False
        self.t_end[i], self.x_end[i] = t_at, y_at

    def check_start(self, i):
        x = self.xs[i, 0]
        if not np.all(np.isfinite(x)):
            self.stop(i, "nonfinite", self.t[0], x, f"state not finite at t={self.t[0]:.4g}")
        elif not np.linalg.norm(x) <= self.bound:
            self.stop(i, "diverged", self.t[0], x,
                      f"|x| exceeded the bound {self.bound:.4g} at t={self.t[0]:.4g}")
        elif self.goal_radius is not None and np.linalg.norm(x - self.goal) <= self.goal_radius:
            self.status[i], self.active[i] = "goal", False

    def take_step(self, rows, t_old, y_old, t_new, y_new, dense, hit, j0, j1):
        """Record one accepted step of the batch ``rows``; return the mask of rows that ended.

        ``hit`` marks rows whose velocity was not finite somewhere in the step (their
        step is not a solution): they end at the step's start.
        """
        t = self.t
        k, d = y_old.shape
        ended = np.zeros(k, bool)
        m = j1 - j0
        if m > 0:
            if t[j1 - 1] == t_new:
                S = np.concatenate([dense(t[j0:j1 - 1]).reshape(k, d, m - 1),
                                    y_new[:, :, None]], axis=2) if m > 1 else y_new[:, :, None]
            else:
                S = dense(t[j0:j1]).reshape(k, d, m)
            S = S.transpose(0, 2, 1)  # (k, m, d)
            finite = np.all(np.isfinite(S), axis=2)
            with np.errstate(all="ignore"):
                ok = finite & (np.linalg.norm(np.where(finite[..., None], S, 0.0), axis=2)
                               <= self.bound)
        else:
            S = np.empty((k, 0, d))
            ok = np.ones((k, 0), bool)
        end_finite = np.all(np.isfinite(y_new), axis=1)
        with np.errstate(all="ignore"):
            end_ok = end_finite & (np.linalg.norm(np.where(end_finite[:, None], y_new, 0.0),
                                                  axis=1) <= self.bound)
        for r in range(k):
            i = rows[r]
            if hit[r]:
                self.stop(i, "nonfinite", t_old, y_old[r], _msg_velocity_not_finite(t_old, t_new))
                ended[r] = True
                continue
            n_ok = m if ok[r].all() else int(np.argmin(ok[r]))
            if self.goal_radius is not None and n_ok:
                inside = np.linalg.norm(S[r, :n_ok] - self.goal, axis=1) <= self.goal_radius
                if inside.any():
                    g = int(np.argmax(inside)) + 1
                    self.xs[i, j0:j0 + g] = S[r, :g]
                    self.n_kept[i] = j0 + g
                    self.status[i], self.active[i] = "goal", False
                    ended[r] = True
                    continue
            self.xs[i, j0:j0 + n_ok] = S[r, :n_ok]
            self.n_kept[i] = j0 + n_ok
            if n_ok < m or not end_ok[r]:
                # left the bound (or became non-finite) inside this step: it ends at the last
                # state it reached inside, the last in-bound sample or the step's start
                if n_ok:
                    t_at, y_at = t[j0 + n_ok - 1], S[r, n_ok - 1]
                else:
                    t_at, y_at = t_old, y_old[r]
                t_bad = t[j0 + n_ok] if n_ok < m else t_new
                bad = S[r, n_ok] if n_ok < m else y_new[r]
                if np.all(np.isfinite(bad)):
                    self.stop(i, "diverged", t_at, y_at, _msg_left_bound(self.bound, t_bad))
                else:
                    self.stop(i, "nonfinite", t_at, y_at, _msg_state_not_finite(t_bad))
                ended[r] = True
        return ended


_SOLVERS = {"RK45": RK45, "RK23": RK23, "DOP853": DOP853, "Radau": Radau, "BDF": BDF,
            "LSODA": LSODA}
_IMPLICIT = ("BDF", "Radau", "LSODA")
#: implicit solvers that take a Jacobian as a sparse matrix (LSODA only dense ones)
_SPARSE_JAC = ("BDF", "Radau")


def _block_jacobian(jac, k, n_dims):
    """The batch's Jacobian for scipy from per-state Jacobians: one dense block for a single
    start, a block-diagonal sparse matrix for several (the starts do not interact). A row
    whose Jacobian is not finite gets zeros, as its velocity is frozen (see ``rhs``)."""
    def batch_jac(_t, y):
        with np.errstate(all="ignore"):
            J = np.array(jac(y.reshape(k, n_dims)), dtype=float).reshape(k, n_dims, n_dims)
        J[~np.all(np.isfinite(J), axis=(1, 2))] = 0.0
        if k == 1:
            return J[0]
        return bsr_matrix((J, np.arange(k), np.arange(k + 1)),
                          shape=(k * n_dims, k * n_dims)).tocsc()
    return batch_jac


def _march(f, st, rows, t0, y0, b, method, budget, rtol, atol, jac=None):
    """Step the batch ``rows`` from (t0, y0) to ``t[b]``, recording every accepted step.

    Rows that end (goal, bound, non-finite) leave the batch, and the solver goes on
    with the others from the same time. Returns ``None`` if every row ended or reached
    ``t[b]``; otherwise ``(rows, t_at, y_at, message)``: the rows still going, the last
    accepted time and states, and why the solver gave up (more than ``budget`` field
    evaluations, or the solver's own failure such as step-size underflow).
    """
    t = st.t
    rows = np.asarray(rows)
    n_dims = y0.shape[1]
    Y = np.array(y0, float)
    t_cur, h, calls = float(t0), None, [0]
    explicit = method not in _IMPLICIT
    stall_msg = _msg_stalled(budget, t0, t[b])
    while rows.size and t_cur < t[b]:
        k = len(rows)
        flags = []

        def rhs(_t, y, k=k, flags=flags):
            calls[0] += 1
            if calls[0] > budget:
                raise _Stalled(stall_msg)
            X = y.reshape(k, n_dims)
            with np.errstate(all="ignore"):
                V = np.asarray(f(X), dtype=float).reshape(k, n_dims)
            # a row whose velocity is not finite is frozen so it cannot poison the batch's
            # error estimate; the step it was frozen in is then not kept for it
            bad = ~np.all(np.isfinite(V), axis=1)
            if bad.any():
                V[bad] = 0.0
            flags.append(bad)
            return V.ravel()

        extra = {}
        if jac is not None and method in _SPARSE_JAC:
            extra["jac"] = _block_jacobian(jac, k, n_dims)
        elif method in _IMPLICIT:
            extra["jac_sparsity"] = block_diag([np.ones((n_dims, n_dims))] * k, format="csc")
        if h is not None:
            extra["first_step"] = min(h, t[b] - t_cur)
        try:
            solver = _SOLVERS[method](rhs, t_cur, Y.ravel(), t[b], rtol=rtol, atol=atol, **extra)
        except _Stalled as exc:
            return rows, t_cur, Y, str(exc)
        n_stages = getattr(solver, "n_stages", None)
        restart = False
        while not restart:
            t_old, y_old = solver.t, solver.y.reshape(k, n_dims).copy()
            del flags[:]
            try:
                message = solver.step()
            except _Stalled as exc:
                return rows, t_old, y_old, str(exc)
            if solver.status == "failed":
                return rows, t_old, y_old, f"solver failed: {message}"
            t_new = solver.t
            y_new = solver.y.reshape(k, n_dims)
            # rows frozen in the accepted attempt (explicit Runge-Kutta: its last n_stages
            # calls; implicit: conservatively, any call of the step)
            recent = flags[-n_stages:] if (explicit and n_stages) else flags
            hit = np.any(recent, axis=0) if recent else np.zeros(k, bool)
            j0 = int(np.searchsorted(t, t_old, side="right"))
            j1 = min(int(np.searchsorted(t, t_new, side="right")), b + 1)
            dense = (lambda tt, s=solver: s.dense_output()(tt)) if j1 - j0 > 0 else None
            with np.errstate(all="ignore"):
                ended = st.take_step(rows, t_old, y_old, t_new, y_new, dense, hit, j0, j1)
            t_cur = t_new
            if solver.status == "finished" or t_cur >= t[b]:
                return None
            if ended.any():
                rows, Y = rows[~ended], y_new[~ended].copy()
                h = solver.h_abs if np.isfinite(solver.h_abs) and solver.h_abs > 0 else None
                restart = True
    return None


def _run_group(march, rows, t0, y0, b):
    """``march(rows, t0, y0, b)`` the batch (:func:`_march` or a compiled one: ``None`` when
    it got through, else ``(rows, t, states, message)`` where it gave up); if it gives up,
    retry each of its rows alone from the point where it gave up, so one bad start cannot
    take the others down.

    Returns ``[(row, t_at, state, message)]`` for the rows that still gave up alone.
    """
    if len(rows) == 0:
        return []
    return _retry_alone(march, march(rows, t0, y0, b), b)


def _retry_alone(march, gave_up, b):
    """The second half of :func:`_run_group`, given what the batch's march returned."""
    if gave_up is None:
        return []
    rows, t_at, Y, msg = gave_up
    if len(rows) == 1:
        return [(rows[0], t_at, Y[0], msg)]
    out = []
    for r, y in zip(rows, Y):
        res = march([r], t_at, y[None], b)
        if res is not None:
            out.append((res[0][0], res[1], res[2][0], res[3]))
    return out


class _Stalled(Exception):
    """Raised inside the right-hand side to stop a solve that takes too many evaluations."""
