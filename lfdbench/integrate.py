"""The rollout engine shared by every field-based method.

``integrate_field`` integrates x' = f(x) for a batch of starts at once
(one vectorised call of ``f`` per solver stage), stops each start at the goal
ball, and bounds divergence: a start whose state leaves the bound or whose
velocity is not finite is frozen, marked and dropped from the batch, so a
diverging rollout ends and never crashes the evaluation. A start that stalls
the explicit solver (a stiff layer) is integrated from there on by implicit BDF,
and its trajectory records it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.sparse import block_diag

from .errors import ConfigError

#: statuses a trajectory can end with
STATUSES = ("horizon", "goal", "diverged", "nonfinite", "solver_failed")
#: what integrates a start once the adaptive solver stalls on it
FALLBACKS = ("bdf", "none")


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
    #: number of windows the horizon is split into; after each window, finished
    #: starts leave the batch
    windows: int = 30
    #: field evaluations one window may take before the explicit solver counts as stalled on
    #: a start (a stiff or blowing-up field can otherwise need millions); the start then goes
    #: to the fallback
    max_evals: int = 2000
    #: what to do with a start whose adaptive solve stalls: ``"bdf"`` integrates it from that
    #: window on by scipy's implicit BDF at the same tolerances (a stiff layer, such as the
    #: thin region where a corrected field turns, is what stalls an explicit solver), recorded
    #: in the trajectory; ``"none"`` stops it as ``solver_failed``
    fallback: str = "bdf"
    #: field evaluations a window may take in the fallback before the start is stopped as
    #: ``solver_failed``
    fallback_max_evals: int = 10000

    def __post_init__(self):
        if self.method not in ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA"):
            raise ConfigError(f"integrator.method: unknown scipy method {self.method!r}")
        for key in ("rtol", "atol"):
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
        return {"library": "scipy.integrate.solve_ivp", **asdict(self)}


@dataclass
class Trajectory:
    """One rollout.

    Attributes
    ----------
    t : ndarray, shape (n_steps,)
        Output times actually reached (truncated at the goal or at divergence).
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
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    status: str
    t_goal: float | None = None
    message: str = ""
    info: dict = field(default_factory=dict)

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
                    settings: IntegratorSettings | None = None) -> list[Trajectory]:
    """Integrate x' = f(x) from a batch of starts.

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

    Returns
    -------
    list of Trajectory, one per start, in order.
    """
    settings = settings or IntegratorSettings()
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("rollout times must be a strictly increasing array of at least 2 samples")
    n_starts, n_dims = x0.shape
    goal = np.zeros(n_dims) if goal is None else np.asarray(goal, float)
    bound_ = math.inf if bound is None else float(bound)

    xs = np.full((n_starts, len(t), n_dims), np.nan)
    xs[:, 0] = x0
    end = np.full(n_starts, len(t))  # number of valid samples per start
    status = np.array(["horizon"] * n_starts, dtype=object)
    messages = [""] * n_starts
    active = np.ones(n_starts, bool)
    fallbacks = np.zeros(n_starts, int)  # windows integrated by the stiff (BDF) fallback

    def settle(i: int, a: int, b: int) -> bool:
        """Check samples a..b-1 of start i at once; True if it finished there."""
        seg = xs[i, a:b]
        finite = np.all(np.isfinite(seg), axis=1)
        norm = np.linalg.norm(np.where(finite[:, None], seg, 0.0), axis=1)
        bad = ~finite | (norm > bound_)
        k_bad = int(np.argmax(bad)) if bad.any() else b - a
        if goal_radius is not None:
            inside = np.linalg.norm(np.where(finite[:, None], seg - goal, np.inf), axis=1) <= goal_radius
            inside[k_bad:] = False
            if inside.any():
                status[i], end[i] = "goal", a + int(np.argmax(inside)) + 1
                return True
        if k_bad < b - a:
            k = a + k_bad
            end[i] = max(k, 1)  # drop the offending sample; keep at least the start
            if not finite[k_bad]:
                status[i], messages[i] = "nonfinite", f"state not finite at t={t[k]:.4g}"
            else:
                status[i] = "diverged"
                messages[i] = f"|x| exceeded the bound {bound_:.4g} at t={t[k]:.4g}"
            return True
        return False

    for i in range(n_starts):
        if settle(i, 0, 1):
            active[i] = False

    edges = np.unique(np.linspace(0, len(t) - 1, settings.windows + 1).round().astype(int))
    # A start whose adaptive solve stalls once stays with the stiff fallback for the rest of its
    # horizon: a stiff field stalls the explicit solver again in every later window, and
    # detecting that costs max_evals evaluations each time.
    stiff = np.zeros(n_starts, bool)
    stiff_from = np.full(n_starts, np.nan)
    for a, b in zip(edges[:-1], edges[1:]):
        if not active.any():
            break
        stalled = []
        for ok, sub, ys, msg in _solve_window(f, xs, np.flatnonzero(active & ~stiff), t, a, b,
                                              bound_, settings, settings.method,
                                              settings.max_evals):
            if not ok and settings.fallback != "none":
                stalled.extend(sub)
            elif not ok:
                for i in sub:
                    status[i], end[i], messages[i] = "solver_failed", a + 1, msg
                    active[i] = False
            else:
                xs[sub, a + 1:b + 1] = ys
        if stalled:
            stiff[stalled] = True
            stiff_from[stalled] = t[a]
        for ok, sub, ys, msg in _solve_window(f, xs, np.flatnonzero(active & stiff), t, a, b,
                                              bound_, settings, "BDF",
                                              settings.fallback_max_evals):
            fallbacks[sub] += 1
            if ok:
                xs[sub, a + 1:b + 1] = ys
                continue
            for i in sub:
                status[i], end[i], active[i] = "solver_failed", a + 1, False
                messages[i] = f"{msg} (BDF, after the adaptive {settings.method} stalled)"
        for i in np.flatnonzero(active):
            if settle(i, a + 1, b + 1):
                active[i] = False
        # A non-finite velocity freezes a start inside the bound; catch it here.
        still = np.flatnonzero(active)
        if still.size:
            with np.errstate(all="ignore"):
                v_end = np.asarray(f(xs[still, b]), float).reshape(len(still), n_dims)
            for j in np.flatnonzero(~np.all(np.isfinite(v_end), axis=1)):
                i = still[j]
                status[i], end[i], active[i] = "nonfinite", b + 1, False
                messages[i] = f"velocity not finite by t={t[b]:.4g}"

    out = []
    for i in range(n_starts):
        k = int(end[i])
        xi = xs[i, :k]
        with np.errstate(all="ignore"):
            vi = np.asarray(f(xi), float) if k else np.empty((0, n_dims))
        t_goal = float(t[k - 1] - t[0]) if status[i] == "goal" else None
        info, msg = {}, messages[i]
        if fallbacks[i]:
            info["fallback_windows"] = int(fallbacks[i])
            info["fallback_from_t"] = float(stiff_from[i] - t[0])
            note = (f"{settings.method} stalled at t={stiff_from[i] - t[0]:.4g}; integrated from "
                    f"there by BDF (implicit, same tolerances; {fallbacks[i]} window(s))")
            msg = f"{msg}; {note}" if msg else note
        out.append(Trajectory(t[:k].copy(), xi.copy(), vi, str(status[i]), t_goal, msg, info))
    return out


def _solve_window(f, xs, idx, t, a, b, bound, settings, method, budget):
    """Integrate the starts ``idx`` from t[a] to t[b] with scipy's ``method``, stopping a
    solve that takes more than ``budget`` field evaluations.

    Yields ``(ok, starts, states (len(starts), b - a, n_dims), message)``. If
    the batch solve fails, each start is retried alone so one bad start cannot
    take the others down. For an implicit method the batch's Jacobian is
    declared block diagonal (starts do not interact), so its finite
    differences cost ``n_dims`` field calls whatever the batch size.
    """
    n_dims = xs.shape[2]

    def solve(sub):
        k = len(sub)
        calls = [0]

        def rhs(_t, y):
            calls[0] += 1
            if calls[0] > budget:
                raise _Stalled(f"integration stalled: more than {budget} field "
                               f"evaluations between t={t[a]:.4g} and t={t[b]:.4g} (stiff or "
                               "blowing-up field)")
            X = y.reshape(k, n_dims)
            with np.errstate(all="ignore"):
                V = np.asarray(f(X), dtype=float).reshape(k, n_dims)
            # Freeze rows that left the bound or produced non-finite velocities:
            # they end at the window's end, and the rest of the batch goes on.
            frozen = ~np.all(np.isfinite(V), axis=1) | ~(np.linalg.norm(X, axis=1) <= bound)
            if frozen.any():
                V[frozen] = 0.0
            return V.ravel()

        y0 = xs[sub, a].ravel()
        extra = {}
        if method in ("BDF", "Radau", "LSODA"):
            extra["jac_sparsity"] = block_diag([np.ones((n_dims, n_dims))] * k, format="csc")
        try:
            sol = solve_ivp(rhs, (t[a], t[b]), y0, method=method, t_eval=t[a + 1:b + 1],
                            rtol=settings.rtol, atol=settings.atol, **extra)
        except _Stalled as exc:
            return False, str(exc)
        if sol.status < 0 or sol.y.shape[1] != b - a:
            return False, sol.message
        return True, sol.y.reshape(k, n_dims, b - a).transpose(0, 2, 1)

    if idx.size == 0:
        return
    ok, res = solve(idx)
    if ok:
        yield True, idx, res, ""
        return
    for i in idx:
        ok_i, res_i = solve(np.array([i]))
        if ok_i:
            yield True, [i], res_i, ""
        else:
            yield False, [i], None, f"solver failed: {res_i}"


class _Stalled(Exception):
    """Raised inside the right-hand side to stop a window that takes too many evaluations."""
