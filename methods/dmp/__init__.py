"""Discrete dynamical movement primitives (Ijspeert et al. 2013).

Per dimension ``j`` the transformation system and the canonical system are

    tau^2 y'' = alpha_z (beta_z (g - y) - tau y') + f(s),      tau s' = -alpha_s s,  s(0) = 1,

with the forcing term

    f(s) = (sum_i psi_i(s) w_ij / sum_i psi_i(s)) s (g_j - y0_j),
    psi_i(s) = exp(-h_i (s - c_i)^2).

The weights are learned from ONE demonstration (the paper's Table 1 setting)
by regressing the target forcing term
``f_target = tau^2 y''_demo - alpha_z (beta_z (g - y_demo) - tau y'_demo)``,
one degree of freedom at a time: locally weighted regression (the paper's
eq. 2.14, ``w_i = s^T Gamma_i f_target / s^T Gamma_i s``), or, optionally,
ordinary least squares on the normalised basis.

Conventions taken from Schaal's original ``dcp.m`` (the code the paper's
DMPs come from): ``alpha_z = 25``, ``beta_z = alpha_z / 4`` (critical
damping); basis centres equally spaced in *time* over the movement and mapped
through the phase, ``c_i = s(t_i)``; widths from the spacing of neighbouring
centres, ``sigma_i = 0.55 (c_i - c_{i+1})``, ``h_i = 1 / (2 sigma_i^2)``.
``dcp.m`` runs its canonical system with ``alpha_x = alpha_z / 3`` and a time
scale of twice the movement duration, so the phase has decayed to
``exp(-alpha_z / 6)`` (about 0.016) when the movement ends. Here ``tau = T``
(the demonstration's duration, as the brief fixes it), and the default
``alpha_s = alpha_z / 6`` keeps that same phase profile over the movement.

A DMP is time-indexed: it generates a trajectory in time from a start, not a
state-feedback field, so :meth:`DMP.rollout` integrates the DMP itself and
:meth:`DMP.predict` raises ``NotImplementedError`` (see its docstring).
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
from scipy.integrate import solve_ivp

from lfdbench import (ConfigError, Demonstration, Interval, Method, Options, Trajectory,
                      finalize_trajectory, numba_version, single_threaded, validate_demos)

#: regressions that fit the forcing-term weights
REGRESSIONS = ("lwr", "lstsq")
#: how the forcing term scales with the start: by (g - y0) (paper) or not at all
AMPLITUDE_SCALINGS = ("goal_offset", "none")
#: ridge added to the LWR denominators, as ``dcp.m`` does (1e-10), so a basis
#: function the phase never visits gets weight 0 rather than 0/0
_LWR_EPS = 1e-10


class DMP(Method):
    """Discrete DMP trained from one demonstration, one degree of freedom at a time.

    Parameters
    ----------
    n_basis : int
        Number of Gaussian basis functions per dimension.
    alpha_z : float
        Spring constant of the transformation system (paper: 25).
    beta_z : float or None
        Damper constant; ``None`` means ``alpha_z / 4`` (critical damping).
    alpha_s : float or None
        Decay of the canonical system with ``tau = T``; ``None`` means
        ``alpha_z / 6``, the phase profile of ``dcp.m`` (see the module notes).
    width_factor : float
        ``sigma_i = width_factor * |c_i - c_{i+1}|`` (``dcp.m``: 0.55).
    regression : {"lwr", "lstsq"}
        Locally weighted regression per basis function (paper), or least
        squares on the normalised basis.
    amplitude_scaling : {"goal_offset", "none"}
        ``"goal_offset"``: the forcing term is scaled by ``(g - y0)`` as in the
        paper; ``"none"``: it is not (the variant of e.g. ``movement_primitives``;
        for sensitivity studies, since ``(g - y0)`` near zero or changing sign
        between starts mirrors or shrinks the learned shape).
    demo_index : int
        Which training demonstration the DMP learns from (0 = the first).
    rtol, atol : float
        Tolerances of the DOP853 integration of the transformation system's
        unit responses (per unit offset ``y0 - g`` and per unit ``g - y0``
        amplitude; see :meth:`DMP.rollout`).
    """

    name = "dmp"
    display_name = "DMP"
    order = 0
    version = "2"  # 2: DOP853 and the rhs compiled (kernels.py); scipy's to rounding
    # numba and the compiled integration, loaded once per sweep worker before it forks its jobs
    preload = (f"{__package__}.kernels",)
    time_indexed = True
    reference = ("A. J. Ijspeert, J. Nakanishi, H. Hoffmann, P. Pastor, S. Schaal, "
                 "'Dynamical Movement Primitives: Learning Attractor Models for Motor "
                 "Behaviors', Neural Computation 25(2):328-373, 2013")
    citations = ("""@article{ijspeert2013dmp,
  author  = {Ijspeert, Auke Jan and Nakanishi, Jun and Hoffmann, Heiko and Pastor, Peter
             and Schaal, Stefan},
  title   = {Dynamical Movement Primitives: Learning Attractor Models for Motor Behaviors},
  journal = {Neural Computation},
  volume  = {25},
  number  = {2},
  pages   = {328--373},
  year    = {2013}
}""",)

    param_constraints = {
        "n_basis": Interval(int, 2, None),
        "alpha_z": Interval(float, 0, None, closed="neither"),
        "beta_z": [None, Interval(float, 0, None, closed="neither")],
        "alpha_s": [None, Interval(float, 0, None, closed="neither")],
        "width_factor": Interval(float, 0, None, closed="neither"),
        "regression": Options(REGRESSIONS),
        "amplitude_scaling": Options(AMPLITUDE_SCALINGS),
        # below the number of training demonstrations: checked in fit
        "demo_index": Interval(int, 0, None),
        "rtol": Interval(float, 0, None, closed="neither"),
        "atol": Interval(float, 0, None, closed="neither"),
    }

    def __init__(self, n_basis: int = 25, alpha_z: float = 25.0, beta_z: float | None = None,
                 alpha_s: float | None = None, width_factor: float = 0.55,
                 regression: str = "lwr", amplitude_scaling: str = "goal_offset",
                 demo_index: int = 0, rtol: float = 1e-8,
                 atol: float = 1e-8):
        self.n_basis = n_basis
        self.alpha_z = alpha_z
        self.beta_z = beta_z
        self.alpha_s = alpha_s
        self.width_factor = width_factor
        self.regression = regression
        self.amplitude_scaling = amplitude_scaling
        self.demo_index = demo_index
        self.rtol = rtol
        self.atol = atol

    # -- resolved constants ----------------------------------------------------
    def _constants(self) -> tuple[float, float, float]:
        """``(alpha_z, beta_z, alpha_s)`` with the ``None`` defaults resolved."""
        alpha_z = float(self.alpha_z)
        beta_z = alpha_z / 4.0 if self.beta_z is None else float(self.beta_z)
        alpha_s = alpha_z / 6.0 if self.alpha_s is None else float(self.alpha_s)
        return alpha_z, beta_z, alpha_s

    def _amplitude(self, goal: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """Per-start factor of the forcing term: ``g - y0`` (paper) or ones.

        Parameters
        ----------
        goal : ndarray, shape (n_dims,)
        starts : ndarray, shape (n_starts, n_dims)

        Returns
        -------
        ndarray, shape (n_starts, n_dims)
        """
        if self.amplitude_scaling == "none":
            return np.ones_like(starts)
        return goal[None, :] - starts

    # -- basis -------------------------------------------------------------------
    def _basis(self, s: np.ndarray) -> np.ndarray:
        """Unnormalised basis activations, shape (n_phases, n_basis), for phases s (n_phases,)."""
        return np.exp(-self.widths_[None, :] * (s[:, None] - self.centers_[None, :]) ** 2)

    def _forcing_shape(self, s: np.ndarray) -> np.ndarray:
        """``sum_i psi_i w_ij / sum_i psi_i * s`` for each dimension, shape (n_phases, n_dims).

        The forcing term is this times ``(g - y0)``.
        """
        psi = self._basis(s)
        return (psi @ self.weights_.T) / psi.sum(axis=1, keepdims=True) * s[:, None]

    # -- learning ----------------------------------------------------------------
    def fit(self, demos: Sequence[Demonstration]) -> "DMP":
        """Learn the forcing-term weights from ``demos[demo_index]``.

        Parameters
        ----------
        demos : sequence of Demonstration
            Training demonstrations, ``x`` and ``xdot`` of shape
            (n_steps, n_dims), each ending at the goal (the origin).
        """
        # tiny matrix products: threaded BLAS only adds synchronisation cost
        with single_threaded():
            return self._fit(demos)

    def _fit(self, demos: Sequence[Demonstration]) -> "DMP":
        start = time.perf_counter()
        self.validate_params()
        demos = validate_demos(demos)
        if not self.demo_index < len(demos):
            raise ConfigError(f"method.demo_index must be an integer in 0..{len(demos) - 1} (one "
                              f"of the {len(demos)} training demonstrations), "
                              f"got {self.demo_index!r}")
        alpha_z, beta_z, alpha_s = self._constants()
        demo = demos[int(self.demo_index)]
        t = demo.t - demo.t[0]
        tau = demo.duration
        y, yd = demo.x, demo.xdot
        # accelerations: second-order finite differences of the given velocities
        ydd = np.gradient(yd, t, axis=0, edge_order=2)
        goal = np.zeros(demo.n_dims)  # the task's goal (LASA: every demo ends at the origin)
        y0 = y[0]
        amplitude = self._amplitude(goal, y0[None, :])[0]  # (n_dims,)

        # centres equally spaced in time over [0, T], mapped through the phase
        self.centers_ = np.exp(-alpha_s * np.linspace(0.0, 1.0, int(self.n_basis)))
        sigma = self.width_factor * np.abs(np.diff(self.centers_))
        sigma = np.append(sigma, sigma[-1])
        self.widths_ = 1.0 / (2.0 * sigma ** 2)

        s = np.exp(-alpha_s * t / tau)
        f_target = tau ** 2 * ydd - alpha_z * (beta_z * (goal - y) - tau * yd)  # (n_steps, n_dims)
        psi = self._basis(s)  # (n_steps, n_basis)
        xi = s[:, None] * amplitude[None, :]  # (n_steps, n_dims): the regressor s (g - y0)
        if self.regression == "lwr":
            num = psi.T @ (xi * f_target)  # (n_basis, n_dims)
            den = psi.T @ (xi ** 2) + _LWR_EPS
            weights = (num / den).T
        else:
            design = psi / psi.sum(axis=1, keepdims=True)
            weights = np.empty((demo.n_dims, int(self.n_basis)))
            for j in range(demo.n_dims):
                weights[j] = np.linalg.lstsq(design * xi[:, j:j + 1], f_target[:, j],
                                             rcond=None)[0]
        self.weights_ = weights
        self.tau_ = float(tau)
        self.goal_ = goal
        self.train_start_ = y0.copy()
        self.n_dims_ = demo.n_dims

        f_fit = self._forcing_shape(s) * amplitude[None, :]
        rms_target = float(np.sqrt(np.mean(f_target ** 2)))
        extent = np.ptp(y, axis=0)
        small = [int(j) for j in np.flatnonzero(np.abs(goal - y0) < 0.05 * np.maximum(extent, 1e-12))]
        if self.amplitude_scaling == "none":
            small = []
        self.fit_info_ = {
            "demo": demo.name, "demo_index": int(self.demo_index), "tau": self.tau_,
            "n_steps": int(demo.n_steps), "regression": self.regression,
            "forcing_rms_residual": float(np.sqrt(np.mean((f_fit - f_target) ** 2))),
            "forcing_rms_target": rms_target,
            "phase_at_T": float(np.exp(-alpha_s)),
            "max_abs_weight": float(np.max(np.abs(weights))),
            "small_amplitude_dims": small,
            "seconds": time.perf_counter() - start,
        }
        if small:
            self.fit_info_["warning"] = (
                f"|g - y0| is under 5% of the demonstration's range in dimension(s) {small}: the "
                "forcing term scales with (g - y0), so those weights are large and sensitive")
        return self

    # -- the field the contract asks for ---------------------------------------------
    def predict(self, X: np.ndarray) -> np.ndarray:
        """Not defined: a DMP has no state-feedback velocity field.

        The DMP's velocity at a position depends on the phase ``s(t)`` (time
        since the start), on the velocity state ``z`` and on the start ``y0``
        through the forcing term, so there is no honest ``f(x)``; evaluating
        the transformation system at some fixed phase would invent a field
        the method does not have. Use :meth:`rollout`: its
        ``Trajectory.xdot`` is the DMP's own velocity, which the metrics use
        for time-indexed methods.

        Raises
        ------
        NotImplementedError
            Always.
        """
        raise NotImplementedError(
            "DMP is time-indexed (time_indexed = True): its velocity depends on the phase s(t), "
            "the velocity state and the start, so it has no state-feedback field f(x). Use "
            "rollout(x0, t); Trajectory.xdot holds the velocity the DMP produces.")

    def rollout(self, x0: np.ndarray, t: np.ndarray, *, goal=None, goal_radius: float | None = None,
                bound: float | None = None, integrator=None) -> list:
        """Generate the DMP trajectory from each start at the requested times.

        The transformation system is linear in ``(y, z)`` and its input
        ``f(s(t))`` depends on the start only through the factor
        ``(g - y0)``, so every start is an exact superposition of two
        responses that do not depend on it::

            y(t) - g = (y0 - g) h(t) + (g - y0) p(t)

        with ``h`` the unforced response to ``y(0) - g = 1, y'(0) = 0`` and
        ``p_j`` the response of dimension j to the unit-amplitude forcing
        term from rest. Both are integrated once per call (DOP853 with this
        method's ``rtol``/``atol``, compiled: :func:`.kernels.dop853`
        does what ``scipy.integrate.solve_ivp(method="DOP853", t_eval=t)``
        does, to rounding, the step sizes amplified by the error estimate's
        cancellation; the harness ``integrator`` settings are for fields and
        do not apply). The phase is the exact
        ``s(t) = exp(-alpha_s t / tau)``; past ``tau`` it keeps decaying, the
        forcing term vanishes and the system converges to ``g``. Each start
        begins at rest.

        Parameters
        ----------
        x0 : ndarray, shape (n_starts, n_dims)
            Starts ``y0``.
        t : ndarray, shape (n_steps,)
            Strictly increasing output times; the DMP starts at ``t[0]``.
        goal : ndarray, shape (n_dims,), optional
            The DMP goal ``g`` and the centre of the goal ball (default: the
            goal it was trained with, the origin).
        goal_radius, bound : float, optional
            Goal-ball stop and divergence bound (``finalize_trajectory``).
        integrator : ignored

        Returns
        -------
        list of lfdbench.integrate.Trajectory, one per start; ``xdot`` is
        the DMP velocity ``y'``.
        """
        self._check_fitted()
        x0 = np.atleast_2d(np.asarray(x0, float))
        t = np.asarray(t, float)
        if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("rollout times must be a strictly increasing array of at least 2 samples")
        n_starts, n_dims = x0.shape
        if n_dims != self.n_dims_:
            raise ValueError(f"starts have {n_dims} dimensions, the DMP was fitted on {self.n_dims_}")
        g = self.goal_ if goal is None else np.asarray(goal, float).reshape(n_dims)
        responses = self._unit_responses(t - t[0])
        if responses is None:
            return [Trajectory(t[:1].copy(), x0[i:i + 1].copy(), np.zeros((1, n_dims)),
                               "solver_failed", None, "DMP integration failed")
                    for i in range(n_starts)]
        h, hd, p, pd = responses  # (n_steps,), (n_steps,), (n_steps, n_dims), (n_steps, n_dims)
        offset = x0 - g[None, :]  # (n_starts, n_dims)
        amplitude = self._amplitude(g, x0)
        trajectories = []
        for i in range(n_starts):
            y = g[None, :] + offset[i] * h[:, None] + amplitude[i] * p
            yd = offset[i] * hd[:, None] + amplitude[i] * pd
            trajectories.append(finalize_trajectory(t, y, yd, goal=g, goal_radius=goal_radius,
                                                    bound=bound))
        return trajectories

    def _integrate_responses(self, rel: np.ndarray, rhs):
        """:meth:`_unit_responses` by scipy's ``solve_ivp`` DOP853 on ``rhs(t, state)``
        (:meth:`_rhs`, or the numpy reference :meth:`_numpy_rhs`): the code before, which
        the tests and ``benchmarks/bench_dmp_rollout.py`` compare with."""
        sol = solve_ivp(rhs, (0.0, float(rel[-1])), self._response_start(), method="DOP853",
                        t_eval=rel, rtol=self.rtol, atol=self.atol)
        if sol.status < 0 or sol.y.shape[1] != len(rel):
            return None
        return self._split_responses(sol.y)

    def _response_start(self) -> np.ndarray:
        """The unit responses' joint start, shape (2 (1 + n_dims),): positions ``[h, p_1..p_n]``
        then velocity states ``z = tau y'``; ``h(0) = 1``, everything else at rest."""
        state0 = np.zeros(2 * (1 + self.n_dims_))
        state0[0] = 1.0
        return state0

    def _split_responses(self, Y: np.ndarray) -> tuple:
        """``(h, h', p, p')`` from the integrated joint state ``Y``, shape (2 (1 + n_dims),
        n_steps) (see :meth:`_unit_responses`)."""
        m, tau = 1 + self.n_dims_, self.tau_
        return Y[0], Y[m] / tau, Y[1:m].T, Y[m + 1:].T / tau

    def _unit_responses(self, rel: np.ndarray):
        """The start-independent responses ``h, h', p, p'`` at times ``rel`` (from 0), by the
        compiled DOP853 (:func:`.kernels.dop853`: scipy's algorithm and tableau, the
        rhs inlined).

        Parameters
        ----------
        rel : ndarray, shape (n_steps,)
            Strictly increasing times from 0.

        Returns
        -------
        tuple ``(h (n_steps,), h' (n_steps,), p (n_steps, n_dims), p' (n_steps, n_dims))``,
        or None where the step size underflows (scipy's ``TOO_SMALL_STEP``) or is NaN (a
        NaN rhs, where scipy's loop would never end).
        """
        kernels = _kernels()
        alpha_z, beta_z, alpha_s = self._constants()
        state0 = self._response_start()
        rtol, atol = float(self.rtol), float(self.atol)
        rel = np.ascontiguousarray(rel, dtype=np.float64)
        h_abs = kernels.initial_step(self._rhs(), 0.0, state0, float(rel[-1]), rtol, atol)
        Y, filled, _ = kernels.dop853(rel, state0, h_abs, rtol, atol, alpha_z, beta_z, alpha_s,
                                      float(self.tau_), *self._kernel_arrays(), *_tableau())
        if filled < len(rel):
            return None
        return self._split_responses(Y)

    def _kernel_arrays(self) -> tuple:
        """centres, widths and weights in the kernels' layout (C-ordered float64)."""
        return tuple(np.ascontiguousarray(a, dtype=np.float64)
                     for a in (self.centers_, self.widths_, self.weights_))

    def _rhs(self):
        """The transformation system's ``rhs(t, state)`` on the compiled kernel
        (:func:`.kernels.rhs`); :meth:`_numpy_rhs` is the same in numpy."""
        alpha_z, beta_z, alpha_s = self._constants()
        kernel = _kernels().rhs
        tau = float(self.tau_)
        centers, widths, weights = self._kernel_arrays()

        def rhs(time_, state):
            return kernel(time_, state, alpha_z, beta_z, alpha_s, tau, centers, widths, weights)

        return rhs

    def _numpy_rhs(self):
        """:meth:`_rhs` in numpy (the reference the kernel is tested against)."""
        alpha_z, beta_z, alpha_s = self._constants()
        tau, m = self.tau_, 1 + self.n_dims_
        centers, widths, weights = self.centers_, self.widths_, self.weights_

        def rhs(time_, state):
            phase = np.exp(-alpha_s * time_ / tau)
            psi = np.exp(-widths * (phase - centers) ** 2)
            force = (weights @ psi) * (phase / psi.sum())
            acc = -alpha_z * (beta_z * state[:m] + state[m:])
            acc[1:] += force
            out = np.empty_like(state)
            out[:m] = state[m:] / tau
            out[m:] = acc / tau
            return out

        return rhs

    def choices(self) -> dict:
        alpha_z, beta_z, alpha_s = self._constants()
        return {
            "training_data": "one demonstration (demo_index; paper: DMPs learn from one), "
                             "one degree of freedom at a time",
            "alpha_z": alpha_z, "beta_z": beta_z,
            "amplitude_scaling": {"goal_offset": "forcing term scaled by (g - y0) (paper eq. 2.3)",
                                  "none": "forcing term not scaled (variant)"}.get(
                                      self.amplitude_scaling, self.amplitude_scaling),
            "alpha_s": alpha_s,
            "alpha_s_rule": "alpha_z/6 with tau = T: the phase profile of Schaal's dcp.m "
                            "(alpha_x = alpha_z/3 on a time scale of 2T); s(T) = exp(-alpha_s)",
            "tau": "duration T of the training demonstration",
            "goal": "the origin (the task's goal); rollout(goal=...) moves it",
            "basis_centres": "c_i = exp(-alpha_s * linspace(0, 1, n_basis)): equally spaced in "
                             "time over [0, T] (dcp.m)",
            "basis_widths": f"h_i = 1/(2 sigma_i^2), sigma_i = {self.width_factor} |c_i - c_(i+1)|, "
                            "last repeated (dcp.m)",
            "n_basis": int(self.n_basis),
            "regression": {"lwr": "locally weighted regression per basis function "
                                  "(paper eq. 2.14), ridge 1e-10 in the denominator (dcp.m)",
                           "lstsq": "least squares on the normalised basis"}.get(self.regression,
                                                                                 self.regression),
            "target_derivatives": "y' = the demonstration's xdot; y'' = numpy.gradient of xdot "
                                  "(second-order finite differences)",
            "initial_velocity": "zero (each rollout starts at rest)",
            "integrator": f"exact superposition of two start-independent responses, each by "
                          f"DOP853 (rtol={self.rtol}, atol={self.atol} per unit "
                          "offset/amplitude): scipy's DOP853 algorithm (solve_ivp with t_eval: "
                          "its tableau, initial step, error norm, step control and dense "
                          "output) compiled with the rhs (numba "
                          f"{numba_version()}, methods/dmp/kernels.py; scipy's result to "
                          "rounding, within scipy's own error where a step decision at the "
                          "tolerance flips); phase solved exactly",
            "predict": "raises NotImplementedError (no state-feedback field)",
        }


_KERNELS: list = []  # the compiled module and scipy's DOP853 tableau, on first use


def _kernels():
    """:mod:`.kernels`, imported once (``preload`` has a sweep worker import it first)."""
    if not _KERNELS:
        from . import kernels

        _KERNELS.extend((kernels, kernels.tableau()))
    return _KERNELS[0]


def _tableau() -> tuple:
    """``scipy.integrate.DOP853``'s coefficients in the kernel's layout, read once."""
    _kernels()
    return _KERNELS[1]
