"""LPV-DS (Figueroa and Billard, CoRL 2018): a GMM-based linear parameter-varying field.

::

    x' = f(x) = sum_k gamma_k(x) (A_k x + b_k),    b_k = -A_k x*,

with ``gamma_k`` the posterior responsibilities of a Gaussian mixture over
positions (:mod:`.mixture`) and the ``A_k`` found by the paper's semidefinite
program (``ds-opt``'s ``optimize_lpv_ds_from_data``, constraint type 2, the
paper's P-QLF formulation)::

    min_{A_k, Q_k}  sum_i |f(x_i) - x'_i|^2
    s.t.            A_k^T P + P A_k = Q_k,   Q_k <= -eps I,   b_k = -A_k x*,

for a P estimated beforehand from the data (:func:`.pqlf.learn_p`, the
original's ``learn_wsaqf``), so that ``V(x) = (x - x*)^T P (x - x*)`` is a
Lyapunov function of the whole field. ``eps = 1e-3`` as in the original. With
``lyapunov="identity"`` P = I and the program is the paper's QLF variant
(constraint type 0, ``A_k^T + A_k <= -eps I``), kept for comparison.

The task gives demonstrations in the target's frame, so ``x* = 0`` and every
``b_k = 0``; the formulas keep ``x*`` for clarity.

The program is solved by cvxpy with Clarabel (default) and, should Clarabel fail
or report anything but an optimum, SCS; the original used YALMIP with PENLAB.
Whatever the solver says, the fitted ``A_k`` and ``P`` are checked afterwards
with numpy's eigenvalues (:func:`.pqlf.lmi_check`): a model whose LMI does not
hold is not returned (:class:`~lfdbench.FitFailed`, status ``"lmi_violated"``).
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from lfdbench import (Demonstration, FitFailed, Interval, InvalidDemonstrationError, Method,
                      Options, resolve_seed, single_threaded, validate_demos)

from .mixture import MixingWeights, dilate_covariances, fit_bic_mixture
from .pqlf import DESCENT_WEIGHT, MIN_EIGENVALUE, learn_p, lmi_check

SOLVERS = ("CLARABEL", "SCS")
#: Clarabel on one thread: left to its default (every core) its threaded PSD work can make a
#: fit depend on the machine's core count, as it did CVF-P's large ones (``polyfield.sos``)
SOLVER_SETTINGS = {"CLARABEL": {"max_threads": 1}}
LYAPUNOV = ("learned", "identity")
#: statuses of cvxpy after which the solution is read (and then checked)
_READ_STATUSES = ("optimal", "optimal_inaccurate")


class LPVDS(Method):
    """LPV-DS with a P-QLF: GMM mixing weights and linear systems certified by one P.

    Parameters
    ----------
    max_components : int
        Largest number of Gaussians tried by the BIC selection (the original's
        ``est_options.maxK = 15``).
    direction_weight : float
        0 (default): the mixture is fitted on positions alone (the original's
        type 1). > 0: on ``[x, direction_weight * x'/|x'|]`` (positions in data
        units), keeping only the position marginal, an approximation of the
        paper's velocity-direction prior.
    rel_dilation : float
        ``rel_dilation_fact`` of the original's covariance dilation (0.25 for 2-D
        data there, 0.75 for 3-D); 0 turns it off.
    subsample : int
        Keep every ``subsample``-th sample of each demonstration (and its last
        one) for the mixture, P and the program (the original's LASA demo: 5).
    eps : float
        Margin of the LMI, ``A_k^T P + P A_k <= -eps I`` (the original's 0.001), in
        the data's units (P is normalised to trace d^2, A in 1/s).
    lyapunov : {"learned", "identity"}
        P estimated from the data (the paper's P-QLF) or P = I (the QLF variant).
    solver : {"CLARABEL", "SCS"}
        The conic solver tried first; the other one is the fallback.
    seed : int or None
        Seed of the EM initialisations. None (the default) takes the job's seed
        when run by the harness, and 0 otherwise.
    """

    name = "lpvds"
    display_name = "LPV-DS"
    preload = ("sklearn.mixture",)  # imported when the method runs, not at discovery
    order = 5
    #: 2: Clarabel on one thread (SOLVER_SETTINGS)
    version = "2"
    reference = ("N. Figueroa and A. Billard, 'A Physically-Consistent Bayesian Non-Parametric "
                 "Mixture Model for Dynamical System Learning', CoRL 2018, PMLR 87:927-946")
    citations = ("""@inproceedings{figueroa2018lpvds,
  author    = {Figueroa, Nadia and Billard, Aude},
  title     = {A Physically-Consistent {Bayesian} Non-Parametric Mixture Model for Dynamical System Learning},
  booktitle = {Proceedings of The 2nd Conference on Robot Learning},
  series    = {Proceedings of Machine Learning Research},
  volume    = {87},
  pages     = {927--946},
  year      = {2018}
}""", """@article{khansarizadeh2014clf,
  author  = {Khansari-Zadeh, S. Mohammad and Billard, Aude},
  title   = {Learning Control {Lyapunov} Function to Ensure Stability of Dynamical System-based Robot Reaching Motions},
  journal = {Robotics and Autonomous Systems},
  volume  = {62},
  number  = {6},
  pages   = {752--765},
  year    = {2014}
}""")

    param_constraints = {
        "max_components": Interval(int, 1, None),
        "direction_weight": Interval(float, 0, None),
        "rel_dilation": Interval(float, 0, 1),
        "subsample": Interval(int, 1, None),
        "eps": Interval(float, 0, None, closed="neither"),
        "lyapunov": Options(LYAPUNOV),
        "solver": Options(SOLVERS),
        "seed": [None, Interval(int, 0, None)],
    }

    def __init__(self, max_components: int = 15, direction_weight: float = 0.0,
                 rel_dilation: float = 0.25, subsample: int = 5, eps: float = 1e-3,
                 lyapunov: str = "learned", solver: str = "CLARABEL", seed: int | None = None):
        self.max_components = max_components
        self.direction_weight = direction_weight
        self.rel_dilation = rel_dilation
        self.subsample = subsample
        self.eps = eps
        self.lyapunov = lyapunov
        self.solver = solver
        self.seed = seed

    # -- data ------------------------------------------------------------------------
    def _training_data(self, demos: list[Demonstration]) -> tuple[np.ndarray, np.ndarray]:
        """Every ``subsample``-th sample of each demonstration and its last one.

        Returns
        -------
        X, Xdot : ndarray, shape (n_samples, n_dims)
        """
        xs, vs = [], []
        for d in demos:
            idx = np.arange(0, d.n_steps, int(self.subsample))
            if idx[-1] != d.n_steps - 1:
                idx = np.append(idx, d.n_steps - 1)
            xs.append(d.x[idx])
            vs.append(d.xdot[idx])
        return np.vstack(xs), np.vstack(vs)

    # -- learning ----------------------------------------------------------------------
    def fit(self, demos: Sequence[Demonstration]) -> "LPVDS":
        """Fit the mixture, the Lyapunov matrix P and the ``A_k``.

        Parameters
        ----------
        demos : sequence of Demonstration
            ``x`` and ``xdot`` of shape (n_steps, n_dims), in the target's frame.

        Raises
        ------
        InvalidDemonstrationError
            Too few samples, or no motion at all.
        FitFailed
            The program failed with every solver, or the LMI check rejects its result.
        """
        # tiny matrices: BLAS threads only add synchronisation on a shared machine
        with single_threaded():
            return self._fit(demos)

    def _fit(self, demos: Sequence[Demonstration]) -> "LPVDS":
        start = time.perf_counter()
        self.validate_params()
        demos = validate_demos(demos)
        X, Xd = self._training_data(demos)
        n_samples, d = X.shape
        if n_samples < d + 2:
            raise InvalidDemonstrationError(
                f"LPV-DS needs at least {d + 2} samples in {d} dimensions, the demonstrations "
                f"give {n_samples} after sub-sampling (subsample={self.subsample})")
        speed = np.linalg.norm(Xd, axis=1)
        if not np.any(speed > 0) or not np.any(np.linalg.norm(X, axis=1) > 0):
            raise InvalidDemonstrationError("LPV-DS needs demonstrations that move away from "
                                            "the origin (all positions or velocities are zero)")
        attractor = np.zeros(d)

        # 1. the mixture over positions (optionally augmented with velocity directions)
        t0 = time.perf_counter()
        features = X
        if self.direction_weight > 0:
            unit = np.divide(Xd, speed[:, None], out=np.zeros_like(Xd), where=speed[:, None] > 0)
            features = np.hstack([X, float(self.direction_weight) * unit])
        gmm, gmm_info = fit_bic_mixture(features, int(self.max_components),
                                        resolve_seed(self.seed))
        means = gmm.means_[:, :d]
        covs = dilate_covariances(gmm.covariances_[:, :d, :d], float(self.rel_dilation))
        gamma = MixingWeights(gmm.weights_, means, covs)
        gmm_info["seconds"] = time.perf_counter() - t0

        # 2. the Lyapunov matrix P
        t0 = time.perf_counter()
        if self.lyapunov == "learned":
            P, p_info = learn_p(X - attractor, Xd)
        else:
            P, p_info = np.eye(d), {"method": "identity (QLF)"}
        P = 0.5 * (P + P.T)
        p_info["seconds"] = time.perf_counter() - t0
        if np.linalg.eigvalsh(P).min() <= 0:
            raise FitFailed("p_not_positive_definite",
                            f"the estimated P has eigenvalues {np.linalg.eigvalsh(P).tolist()}",
                            {"lyapunov": p_info, "mixture": gmm_info})

        # 3. the semidefinite program for the A_k
        H = gamma(X)
        A, sdp_info = _solve_program(X - attractor, Xd, H, P, float(self.eps), self.solver)
        if A is None:
            raise FitFailed("solver_failed", "the LPV-DS program was not solved by "
                            + " or ".join(a["solver"] for a in sdp_info["attempts"]),
                            {"program": sdp_info, "lyapunov": p_info, "mixture": gmm_info})

        certificate = lmi_check(A, P, float(self.eps))
        fit_info = {"n_samples": int(n_samples), "n_components": int(len(gmm.weights_)),
                    "mixture": gmm_info, "lyapunov": p_info, "program": sdp_info,
                    "certificate": certificate,
                    "train_rmse": float(np.sqrt(np.mean(np.sum(
                        (np.einsum("nk,kij,nj->ni", H, A, X - attractor) - Xd) ** 2, axis=1)))),
                    "seconds": time.perf_counter() - start}
        if not certificate["verified"]:
            raise FitFailed("lmi_violated",
                            "LPV-DS stability LMI does not hold on the fitted parameters: max "
                            f"eig(A_k^T P + P A_k) = {certificate['max_eig_lmi']:.3g}, min eig P "
                            f"= {certificate['min_eig_P']:.3g}", fit_info)
        self.fit_info_ = fit_info
        self.priors_ = np.asarray(gmm.weights_, float)
        self.means_ = means
        self.covariances_ = covs
        self.A_ = A
        self.b_ = -np.einsum("kij,j->ki", A, attractor)
        self.P_ = P
        self.attractor_ = attractor
        self.gamma_ = gamma
        return self

    def verify(self) -> dict:
        """The LMI check on the stored parameters (see :func:`.pqlf.lmi_check`)."""
        self._check_fitted()
        return lmi_check(self.A_, self.P_, float(self.eps))

    # -- the field ------------------------------------------------------------------------
    def predict(self, X: np.ndarray) -> np.ndarray:
        """``sum_k gamma_k(x) (A_k x + b_k)``.

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims)

        Returns
        -------
        ndarray, shape (n_points, n_dims)
        """
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, float))
        H = self.gamma_(X)
        local = np.einsum("kij,nj->nki", self.A_, X) + self.b_[None]
        return np.einsum("nk,nki->ni", H, local)

    def lyapunov_function(self, X: np.ndarray) -> np.ndarray:
        """``V(x) = (x - x*)^T P (x - x*)`` at states ``X`` ``(n_points, n_dims)``: ``(n_points,)``."""
        self._check_fitted()
        D = np.atleast_2d(np.asarray(X, float)) - self.attractor_
        return np.einsum("ni,ij,nj->n", D, self.P_, D)

    def choices(self) -> dict:
        return {
            "mixture": ("BIC-selected EM GMM (sklearn GaussianMixture, full covariances, "
                        f"k-means init, 1 run per K, reg_covar 1e-6, K = 1..{self.max_components}, "
                        f"seed {resolve_seed(self.seed)}): the original code's est_options.type = 1, "
                        "in place of the paper's physically-consistent DP-GMM Gibbs sampler"),
            "mixture_features": ("positions" if self.direction_weight == 0 else
                                 f"[x, {self.direction_weight} * x'/|x'|], position marginal kept"),
            "covariance_dilation": (f"adjust_Covariances, tot_dilation_factor 1, rel_dilation_fact "
                                    f"{self.rel_dilation}" if self.rel_dilation > 0 else "none"),
            "mixing": "gamma_k(x) = posterior responsibility of the position mixture",
            "attractor": "origin (the task's target frame): b_k = -A_k x* = 0",
            "preprocessing": f"every {self.subsample}-th sample of each demonstration and its "
                             "last; velocities as given by the task",
            "lyapunov": ("P learned as learn_wsaqf (L = 0): min sum psi^2 [psi > 0] - "
                         f"{DESCENT_WEIGHT} psi^2 [psi < 0], eig(P) >= {MIN_EIGENVALUE}, trace P "
                         "= d^2, from P = I; scipy SLSQP, finite differences, maxiter 1000, "
                         "ftol 1e-10 (the original: fmincon interior point)"
                         if self.lyapunov == "learned" else "P = I (the QLF variant)"),
            "program": (f"min sum_i |f(x_i) - x'_i|^2 / n s.t. A_k^T P + P A_k = Q_k, "
                        f"Q_k <= -{self.eps} I (optimize_lpv_ds_from_data, constraint type 2; "
                        "the sum divided by n only rescales the objective)"),
            "solver": f"cvxpy with {self.solver}, fallback "
                      f"{[s for s in SOLVERS if s != self.solver][0]} (the original: YALMIP + PENLAB); "
                      f"settings {SOLVER_SETTINGS}",
            "post_fit_check": "numpy eigvalsh: P > 0 and eig_max(A_k^T P + P A_k) < 0 for all k; "
                              "the margin -eps within 1e-6 of the scale reported as margin_met",
        }


def _solve_program(X: np.ndarray, Xd: np.ndarray, H: np.ndarray, P: np.ndarray, eps: float,
                   first_solver: str) -> tuple[np.ndarray | None, dict]:
    """The LPV-DS semidefinite program for the ``A_k`` given P and the mixing weights.

    Parameters
    ----------
    X, Xd : ndarray, shape (n_samples, n_dims)
        Positions relative to the attractor, and velocities.
    H : ndarray, shape (n_samples, n_components)
        Mixing weights at the samples.
    P : ndarray, shape (n_dims, n_dims)
    eps : float
    first_solver : str
        Tried first; the other of :data:`SOLVERS` is the fallback.

    Returns
    -------
    A : ndarray, shape (n_components, n_dims, n_dims), or None if no solver succeeded
    info : dict
        Every attempt's solver, status, objective and time.
    """
    import cvxpy as cp

    n, d = X.shape
    K = H.shape[1]
    A_vars = [cp.Variable((d, d), name=f"A_{k}") for k in range(K)]
    Q_vars = [cp.Variable((d, d), symmetric=True, name=f"Q_{k}") for k in range(K)]
    pred = sum(cp.multiply(H[:, [k]], X @ A_vars[k].T) for k in range(K))
    objective = cp.Minimize(cp.sum_squares(pred - Xd) / n)
    constraints = []
    for A_k, Q_k in zip(A_vars, Q_vars):
        constraints += [A_k.T @ P + P @ A_k == Q_k, Q_k << -eps * np.eye(d)]
    problem = cp.Problem(objective, constraints)
    order = [first_solver] + [s for s in SOLVERS if s != first_solver]
    attempts = []
    for solver in order:
        t0 = time.perf_counter()
        try:
            problem.solve(solver=solver, **SOLVER_SETTINGS.get(solver, {}))
            status, error = str(problem.status), None
        except Exception as exc:  # a solver error: try the fallback, and record why
            status, error = "solver_error", f"{type(exc).__name__}: {exc}"
        attempt = {"solver": solver, "status": status, "seconds": time.perf_counter() - t0}
        if error:
            attempt["error"] = error
        if status in _READ_STATUSES and all(a.value is not None for a in A_vars):
            attempt["objective"] = float(problem.value)
            attempts.append(attempt)
            A = np.array([a.value for a in A_vars])
            return A, {"attempts": attempts, "solver_used": solver, "status": status,
                       "objective": float(problem.value),
                       "objective_units": "mean squared velocity error, (data units / s)^2",
                       "n_variables": int(sum(v.size for v in problem.variables()))}
        attempts.append(attempt)
    return None, {"attempts": attempts, "solver_used": None}
