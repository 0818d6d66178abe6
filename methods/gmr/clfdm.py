"""CLF-DM: a learned control Lyapunov function that stabilises a regression field.

Khansari-Zadeh and Billard (2014), "Learning control Lyapunov function to
ensure stability of dynamical system-based robot reaching motions", Robotics
and Autonomous Systems 62(6):752-765. Three steps:

1. a base field ``f(x)`` by Gaussian mixture regression (GMR) on ``[x; x']``
   (EM by scikit-learn); it reproduces the demonstrations but is not stable;
2. a control Lyapunov function of the *weighted sum of asymmetric quadratic
   functions* (WSAQF) form, learned from the demonstrations::

       V(x) = p_0 x^T P_0 x + sum_l p_l beta_l(x) (x^T P_l (x - mu_l))^2,
       beta_l(x) = 1 if x^T P_l (x - mu_l) >= 0 else 0,

   by minimising the paper's objective over the samples,
   ``J = sum (1+w)/2 sign(psi) psi^2 + (1-w)/2 psi^2`` with
   ``psi = grad V^T x' / (|grad V| |x'|)`` (the squared cosine where V would
   rise along the demonstration, and a small reward ``-w psi^2`` where it
   falls), subject to ``P_l`` positive definite;
3. online, the smallest correction along ``-grad V`` that makes V decrease at
   least at rate ``rho``::

       u(x) = -(grad V^T f + rho(x)) / |grad V|^2 grad V  if grad V^T f + rho(x) > 0,

   so ``predict(x) = f(x) + u(x)`` and ``grad V^T predict(x) <= -rho(x) < 0``
   for every ``x != 0``.

Parametrisation (a choice the paper leaves open; the original MATLAB code
passes eigenvalue constraints to fmincon): each ``P_l`` is symmetric (an
antisymmetric part adds nothing, since ``mu_l`` is free) and written as
``tol I + (1 - n tol) M / tr(M)`` with ``M = C C^T``: exactly the original
code's feasible set (eigenvalues of ``P_l`` at least ``tol_mat_bias``, trace
one: its ``upperBoundEigenValue``), so an unconstrained quasi-Newton method
(L-BFGS-B, analytic gradient) solves the constrained problem. Priors are a
softmax (positive, summing to one: the code's ``optimizePriors``).

The field and its Jacobian are evaluated by compiled kernels (:mod:`.kernels`, numba): an
ODE solver calls them on one to a few points at a time, where numpy's per-call dispatch
dominated (~0.1 ms a call). ``_numpy_predict`` and ``_numpy_jacobian`` are the same
formulas in numpy, the kernels' reference in the tests.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
from scipy.optimize import minimize
from scipy.special import softmax

from lfdbench import (Boolean, ConfigError, Demonstration, FitFailed, Interval,
                      InvalidDemonstrationError, Method, Options, numba_version, resolve_seed,
                      single_threaded, validate_demos)

from .mixture import CompiledKernels, StackedGMR, compiled_kernels

RHO_FORMS = ("code", "paper")


class CLFDM(CompiledKernels, Method):
    """CLF-DM (Khansari-Zadeh and Billard 2014) with a GMR base field.

    Parameters
    ----------
    n_components : int
        K, Gaussian components of the GMR base field.
    n_asymmetric : int
        L >= 0, asymmetric quadratic terms of the WSAQF energy (the original
        code's ``Vxf0.L``).
    w : float
        Weight of the reward for demonstrated velocities along which V falls
        (the paper's w-bar, the code's ``Vxf0.w``).
    tol_mat_bias : float
        Lower bound on the eigenvalues of every ``P_l`` (trace one), in
        ``(0, 1/n_dims)``.
    optimize_priors : bool
        Learn the component weights ``p_l`` (else uniform).
    upper_bound_eigenvalue : bool
        Fix ``trace(P_l) = 1`` (the code's ``upperBoundEigenValue``); if
        False, ``P_l = tol I + C C^T``.
    rho_form : {"code", "paper"}
        Minimum decrease rate of the online correction. ``"code"``:
        ``rho0 (1 - exp(-kappa0 |x|^2)) |grad V|`` (the original
        ``DS_stabilizer``: rho0 is then a speed in the data's units, and the
        correction does not depend on the arbitrary scale of V); ``"paper"``:
        ``rho0 (1 - exp(-kappa0 |x|))`` (a rate of V, for V in the original
        code's normalisation, see ``energy_scale_``).
    rho0, kappa0 : float
        Parameters of rho.
    subsample : int
        Use every ``subsample``-th demonstration sample for both fits.
    max_iter : int
        Iteration limit of the CLF optimiser.
    tol_stopping : float
        Stopping tolerance of the CLF optimiser (relative objective change
        and projected-gradient norm).
    n_restarts : int
        CLF optimisations from different initial guesses; the best is kept.
        The first starts at the original code's guess (uniform priors,
        ``P_l = I / n``, ``mu_l`` near 0); the others from its random guess.
    gmm_reg_covar : float
        Added to the diagonal of each GMM covariance (data units squared).
    gmm_n_init : int
        EM initialisations (k-means) of the GMM; the best likelihood is kept.
    gmm_max_iter : int
        EM iteration limit.
    seed : int or None
        Seed of EM initialisation and CLF initial guesses. None (the default) takes the job's
        seed when run by the harness, and 0 otherwise.
    """

    name = "clfdm"
    display_name = "CLFDM"
    # imported when the method runs, not at discovery: scikit-learn's EM, and the compiled
    # field (numba and its kernels, loaded once per sweep worker before it forks its jobs)
    preload = ("sklearn.mixture", f"{__package__}.kernels")
    order = 2
    version = "3"  # 2: the field compiled (kernels.py); same formulas, rounding-level differences
    # 3: compiled_field(): the rollouts on the compiled RK45 and BDF (rounding-level differences)
    reference = ("S. M. Khansari-Zadeh and A. Billard, 'Learning control Lyapunov function "
                 "to ensure stability of dynamical system-based robot reaching motions', "
                 "Robotics and Autonomous Systems 62(6):752-765, 2014")
    citations = ("""@article{khansarizadeh2014clfdm,
  author  = {Khansari-Zadeh, S. Mohammad and Billard, Aude},
  title   = {Learning control {Lyapunov} function to ensure stability of dynamical
             system-based robot reaching motions},
  journal = {Robotics and Autonomous Systems},
  volume  = {62},
  number  = {6},
  pages   = {752--765},
  year    = {2014}
}""",)

    param_constraints = {
        "n_components": Interval(int, 1, None),
        "n_asymmetric": Interval(int, 0, None),
        "w": Interval(float, 0, None),
        # below 1/n_dims when trace(P_l) = 1: checked in fit, where n_dims is known
        "tol_mat_bias": Interval(float, 0, None, closed="neither"),
        "optimize_priors": Boolean(),
        "upper_bound_eigenvalue": Boolean(),
        "rho_form": Options(RHO_FORMS),
        "rho0": Interval(float, 0, None),
        "kappa0": Interval(float, 0, None, closed="neither"),
        "subsample": Interval(int, 1, None),
        "max_iter": Interval(int, 1, None),
        "tol_stopping": Interval(float, 0, None, closed="neither"),
        "n_restarts": Interval(int, 1, None),
        "gmm_reg_covar": Interval(float, 0, None, closed="neither"),
        "gmm_n_init": Interval(int, 1, None),
        "gmm_max_iter": Interval(int, 1, None),
        "seed": [None, Interval(int, 0, None)],
    }

    def __init__(self, n_components: int = 10, n_asymmetric: int = 1, w: float = 1e-4,
                 tol_mat_bias: float = 0.1, optimize_priors: bool = True,
                 upper_bound_eigenvalue: bool = True, rho_form: str = "code",
                 rho0: float = 1.0, kappa0: float = 0.1, subsample: int = 1,
                 max_iter: int = 500, tol_stopping: float = 1e-10, n_restarts: int = 1,
                 gmm_reg_covar: float = 1e-6, gmm_n_init: int = 1, gmm_max_iter: int = 500,
                 seed: int | None = None):
        self.n_components = n_components
        self.n_asymmetric = n_asymmetric
        self.w = w
        self.tol_mat_bias = tol_mat_bias
        self.optimize_priors = optimize_priors
        self.upper_bound_eigenvalue = upper_bound_eigenvalue
        self.rho_form = rho_form
        self.rho0 = rho0
        self.kappa0 = kappa0
        self.subsample = subsample
        self.max_iter = max_iter
        self.tol_stopping = tol_stopping
        self.n_restarts = n_restarts
        self.gmm_reg_covar = gmm_reg_covar
        self.gmm_n_init = gmm_n_init
        self.gmm_max_iter = gmm_max_iter
        self.seed = seed

    # -- learning ------------------------------------------------------------
    def fit(self, demos: Sequence[Demonstration]) -> "CLFDM":
        """Fit the GMR base field and the WSAQF control Lyapunov function.

        Parameters
        ----------
        demos : sequence of Demonstration
            ``x``, ``xdot`` of shape (n_steps, n_dims), goal at the origin.
        """
        # The arrays are tiny (thousands x 4): threaded BLAS only adds synchronisation, which
        # on a busy 2-core machine tripled the fit time.
        with single_threaded():
            return self._fit(demos)

    def _fit(self, demos: Sequence[Demonstration]) -> "CLFDM":
        t_start = time.perf_counter()
        self.validate_params()
        self.__dict__.pop("_kernel_args", None)
        demos = validate_demos(demos)
        n_dims = demos[0].n_dims
        if self.upper_bound_eigenvalue and not self.tol_mat_bias < 1.0 / n_dims:
            raise ConfigError(f"method.tol_mat_bias must be below 1/n_dims = {1.0 / n_dims:.3g} "
                              f"when trace(P_l) = 1 (upper_bound_eigenvalue), "
                              f"got {self.tol_mat_bias!r}")
        step = int(self.subsample)
        X = np.vstack([d.x[::step] for d in demos])
        Xd = np.vstack([d.xdot[::step] for d in demos])
        k = int(self.n_components)
        needed = k * (2 * n_dims + 1)  # a full covariance in 2n dims needs 2n + 1 points
        if len(X) < needed:
            raise InvalidDemonstrationError(
                f"clfdm: {len(X)} samples (after taking every {step}th) are too few for "
                f"n_components K={k}: a GMM on [x; xdot] needs at least K*(2*n_dims+1) = "
                f"{needed}; lower K or give more data")

        from sklearn.mixture import GaussianMixture  # in `preload`: kept out of process starts

        t0 = time.perf_counter()
        gmm = GaussianMixture(n_components=k, covariance_type="full", reg_covar=self.gmm_reg_covar,
                              n_init=self.gmm_n_init, max_iter=self.gmm_max_iter,
                              random_state=resolve_seed(self.seed)).fit(np.hstack([X, Xd]))
        self.gmr_ = StackedGMR(gmm.weights_, gmm.means_, gmm.covariances_, n_dims)
        gmm_info = {"library": "sklearn.mixture.GaussianMixture", "converged": bool(gmm.converged_),
                    "n_iter": int(gmm.n_iter_), "lower_bound": float(gmm.lower_bound_),
                    "seconds": time.perf_counter() - t0}

        t0 = time.perf_counter()
        clf_info = self._fit_energy(X, Xd)
        clf_info["seconds"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        verify = self._verify(X)  # on the compiled field the rollouts use
        verify["seconds"] = time.perf_counter() - t0
        kernels = compiled_kernels()
        field = {"kernel": f"{__package__}.kernels (numba)", "numba": kernels.NUMBA_VERSION,
                 "cache": kernels.CACHE_FOLDER,
                 # once per process: a sweep worker's import, inherited by its forked jobs
                 "load_s": kernels.LOAD_SECONDS}
        self.fit_info_ = {"n_samples": int(len(X)), "gmm": gmm_info, "clf": clf_info,
                          "verification": verify, "field": field,
                          "seconds": time.perf_counter() - t_start}
        if not verify["passed"]:
            raise FitFailed("certificate_violated",
                            f"the corrected field does not decrease V everywhere on the check "
                            f"sample ({verify['vdot_violations']} points)", self.fit_info_)
        return self

    def _fit_energy(self, X: np.ndarray, Xd: np.ndarray) -> dict:
        """Learn the WSAQF energy; sets ``energy_`` and ``energy_scale_``."""
        speed = np.linalg.norm(Xd, axis=1)
        radius = np.linalg.norm(X, axis=1)
        # psi is undefined where x' = 0 or at the goal (grad V = 0): the code scores them 0
        keep = (speed > 1e-9 * speed.max()) & (radius > 1e-9 * radius.max())
        if keep.sum() < 1:
            raise InvalidDemonstrationError("clfdm: no demonstration sample with nonzero velocity "
                                            "away from the goal")
        # Learn in x / s (s = largest |x|): psi only sees directions of grad V, so this is an
        # exact change of variables that keeps mu_l and the quartic terms of order one.
        scale = float(radius.max())
        Z = X[keep] / scale
        U = Xd[keep] / speed[keep, None]
        problem = _EnergyProblem(Z, U, self.n_asymmetric, self.w, self.tol_mat_bias,
                                 self.optimize_priors, self.upper_bound_eigenvalue)
        rng = np.random.default_rng(resolve_seed(self.seed))
        runs = []
        for r in range(self.n_restarts):
            theta0 = problem.initial_guess(rng, random=r > 0)
            j0 = problem.objective(theta0)[0]
            res = minimize(problem.objective, theta0, jac=True, method="L-BFGS-B",
                           options={"maxiter": self.max_iter, "ftol": self.tol_stopping,
                                    "gtol": self.tol_stopping})
            runs.append((float(res.fun), res, j0))
        best_j, res, j0 = min(runs, key=lambda run: run[0])
        if not np.isfinite(best_j):
            raise FitFailed("clf_nonfinite", "the CLF objective is not finite at the optimum",
                            {"message": str(res.message)})
        priors, mus, mats = problem.unpack(res.x)
        self.energy_ = _WSAQF(priors, mus, mats, scale)
        # The original code's scale of V in data units (priors summing to one, then V divided
        # by sum_l det P_l as learnEnergy does); it matters only for rho_form="paper".
        unit = priors[0] / scale ** 2 + priors[1:].sum() / scale ** 4
        self.energy_scale_ = float(1.0 / (unit * sum(np.linalg.det(P) for P in mats)))

        g = self.energy_.grad(X[keep])
        agree = np.sum(g * Xd[keep], axis=1) < 0
        eig = np.array([np.linalg.eigvalsh(P) for P in mats])
        return {
            "optimizer": "scipy.optimize.minimize(method='L-BFGS-B'), analytic gradient",
            "parametrisation": ("P_l = tol I + (1 - n tol) C C^T / tr(C C^T) (symmetric, "
                                "eig >= tol, trace 1)" if self.upper_bound_eigenvalue else
                                "P_l = tol I + C C^T (symmetric, eig >= tol)")
                               + ("; priors = softmax" if self.optimize_priors
                                  else "; uniform priors"),
            "status": int(res.status), "message": str(res.message), "success": bool(res.success),
            "n_iter": int(res.nit), "n_fev": int(res.nfev), "restarts": len(runs),
            "objective_initial": float(j0), "objective_final": best_j,
            "objective_per_restart": [run[0] for run in runs],
            "n_samples": int(keep.sum()), "length_scale": scale,
            "fraction_demo_velocities_descending": float(agree.mean()),
            "priors": priors.tolist(), "mu": (mus * scale).tolist(),
            "min_eigenvalue_per_P": eig.min(axis=1).tolist(),
            "constraint_margin_eigenvalue": float(eig.min() - self.tol_mat_bias),
            "trace_per_P": eig.sum(axis=1).tolist(),
            "constraint_margin_prior": float(priors.min()),
        }

    def _verify(self, X: np.ndarray) -> dict:
        """Check V > 0 and grad V^T predict < 0 on a dense sample of a box around the data."""
        lo, hi = X.min(axis=0), X.max(axis=0)
        pad = 0.5 * (hi - lo) + 1e-9
        lo, hi = lo - pad, hi + pad
        n_dims = X.shape[1]
        if n_dims <= 2:
            axes = [np.linspace(a, b, 101 if n_dims == 2 else 2001) for a, b in zip(lo, hi)]
            P = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, n_dims)
        else:
            P = np.random.default_rng(resolve_seed(self.seed)).uniform(lo, hi, size=(20000, n_dims))
        r = np.linalg.norm(P, axis=1)
        P = P[r > 1e-3 * r.max()]  # "away from the origin"
        V = self.energy_(P)
        g = self.energy_.grad(P)
        vdot = np.sum(g * self.predict(P), axis=1)
        v_ratio = V / np.sum(P * P, axis=1)
        return {
            "box_low": lo.tolist(), "box_high": hi.tolist(), "n_points": int(len(P)),
            "min_V_over_norm2": float(v_ratio.min()),
            "max_vdot": float(vdot.max()),
            "max_vdot_plus_rho": float(np.max(vdot + self._rho(P, np.sum(g * g, axis=1)))),
            "vdot_violations": int(np.sum(vdot >= 0)),
            "passed": bool(v_ratio.min() > 0 and np.all(vdot < 0)),
        }

    # -- the field -----------------------------------------------------------
    def base_field(self, X: np.ndarray) -> np.ndarray:
        """GMR velocities before the correction, shape (n_points, n_dims)."""
        self._check_fitted()
        return self.gmr_(np.atleast_2d(np.asarray(X, float)))

    def lyapunov(self, X: np.ndarray) -> np.ndarray:
        """The learned V at states ``X`` (n_points, n_dims), shape (n_points,)."""
        self._check_fitted()
        return self.energy_scale_ * self.energy_(np.atleast_2d(np.asarray(X, float)))

    def lyapunov_grad(self, X: np.ndarray) -> np.ndarray:
        """grad V at states ``X`` (n_points, n_dims), same shape."""
        self._check_fitted()
        return self.energy_scale_ * self.energy_.grad(np.atleast_2d(np.asarray(X, float)))

    def _rho(self, X: np.ndarray, g2: np.ndarray) -> np.ndarray:
        """Minimum decrease rate of ``energy_`` (unscaled V) where ``|grad|^2 = g2``, shape (N,)."""
        if self.rho_form == "code":
            r2 = np.einsum("ni,ni->n", X, X)
            return self.rho0 * (1.0 - np.exp(-self.kappa0 * r2)) * np.sqrt(g2)
        r = np.sqrt(np.einsum("ni,ni->n", X, X))
        # V = energy_scale_ * energy_, so the paper's bound on dV/dt is divided by the scale
        return self.rho0 * (1.0 - np.exp(-self.kappa0 * r)) / self.energy_scale_

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Stabilised velocities ``f(x) + u(x)``, by the compiled kernel
        (:func:`.kernels.predict`; :meth:`_numpy_predict` is the same in numpy).

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims)

        Returns
        -------
        ndarray, shape (n_points, n_dims)
        """
        X = self._states(X)
        kernels = compiled_kernels()
        return kernels.predict(kernels.as_states(X), *self._field_args())

    def _numpy_predict(self, X: np.ndarray) -> np.ndarray:
        """:meth:`predict` in numpy (the reference the kernel is tested against)."""
        X = self._states(X)
        F = self.gmr_(X)
        g = self.energy_.grad(X)
        g2 = np.einsum("ni,ni->n", g, g)
        excess = np.einsum("ni,ni->n", g, F) + self._rho(X, g2)
        active = (excess > 0) & (g2 > 0)  # g = 0 only at the goal, where excess = 0
        lam = np.divide(excess, g2, out=np.zeros_like(excess), where=active)
        return F - lam[:, None] * g

    def _field_args(self) -> tuple:
        """The compiled kernels' arguments after the states: the fitted arrays (copied once
        per fit into the kernels' layout, and not pickled) and the rho parameters."""
        arrays = self._kernel_arrays(
            (self.gmr_, self.energy_),
            lambda: compiled_kernels().field_arrays(self.gmr_, self.energy_))
        return (*arrays, self.rho_form == "code", float(self.rho0), float(self.kappa0),
                float(self.energy_scale_))

    def compiled_field(self):
        """:meth:`predict` and :meth:`jacobian` as compiled functions
        (:func:`.kernels.clfdm_compiled_field`), for the integrator's compiled RK45 and BDF."""
        self._check_fitted()
        return compiled_kernels().clfdm_compiled_field(self._field_args())

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """Jacobians of :meth:`predict`, shape ``(n_points, n_dims, n_dims)``.

        Where the correction is off, the GMR's; where it is on (``u = -lam grad V``,
        ``lam = excess / |grad V|^2``), ``J_f - grad V (grad lam)^T - lam H`` with ``H`` the
        Hessian of V. The field is only piecewise smooth (the switch and the WSAQF's
        ``max(0, .)``): on a switch this is the Jacobian of the side the state is on. The
        harness integrator's implicit fallback uses it instead of finite differences. Computed
        by the compiled kernel (:func:`.kernels.jacobian`; :meth:`_numpy_jacobian` in numpy).

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims)

        Returns
        -------
        ndarray, shape (n_points, n_dims, n_dims)
        """
        X = self._states(X)
        kernels = compiled_kernels()
        return kernels.jacobian(kernels.as_states(X), *self._field_args())

    def _numpy_jacobian(self, X: np.ndarray) -> np.ndarray:
        """:meth:`jacobian` in numpy (the reference the kernel is tested against)."""
        X = self._states(X)
        F = self.gmr_(X)
        JF = self.gmr_.jacobian(X)
        g = self.energy_.grad(X)
        H = self.energy_.hessian(X)
        g2 = np.einsum("ni,ni->n", g, g)
        Hg = np.einsum("nij,nj->ni", H, g)
        excess = np.einsum("ni,ni->n", g, F) + self._rho(X, g2)
        active = (excess > 0) & (g2 > 0)
        if not active.any():
            return JF
        r2 = np.einsum("ni,ni->n", X, X)
        safe_g2 = np.where(active, g2, 1.0)
        if self.rho_form == "code":
            decay = np.exp(-self.kappa0 * r2)
            root = np.sqrt(safe_g2)
            grad_rho = self.rho0 * (2 * self.kappa0 * (decay * root)[:, None] * X
                                    + ((1.0 - decay) / root)[:, None] * Hg)
        else:
            r = np.sqrt(r2)
            safe_r = np.where(r > 0, r, 1.0)
            grad_rho = (self.rho0 * self.kappa0 * (np.exp(-self.kappa0 * r) / safe_r)[:, None] * X
                        / self.energy_scale_)
        grad_excess = (np.einsum("nji,nj->ni", JF, g) + np.einsum("nij,nj->ni", H, F)
                       + grad_rho)
        lam = np.where(active, excess / safe_g2, 0.0)
        grad_lam = (grad_excess / safe_g2[:, None]
                    - (2 * excess / safe_g2 ** 2)[:, None] * Hg)
        correction = g[:, :, None] * grad_lam[:, None, :] + lam[:, None, None] * H
        return JF - np.where(active[:, None, None], correction, 0.0)

    def choices(self) -> dict:
        return {
            "base_regression": "GMR on [x; xdot] (joint GMM by EM, sklearn, k-means init, full "
                               "covariances), in the data units (mm, mm/s)",
            "rho_form": self.rho_form,
            "rho_definition": ("rho0 (1 - exp(-kappa0 |x|^2)) |grad V| (original DS_stabilizer)"
                               if self.rho_form == "code" else
                               "rho0 (1 - exp(-kappa0 |x|)) (paper), V in the original code's "
                               "scale"),
            "rho_default_reason": "code: rho0 is then a speed (mm/s) and the correction is "
                                  "invariant to the arbitrary scale of V; rho0=1, kappa0=0.1 are "
                                  "the original demo's values for that form",
            "correction_switch": "u applied where grad V^T f + rho > 0 (the code uses >=; "
                                 "same field)",
            "field_evaluation": "predict and jacobian by compiled numba kernels (one loop per "
                                "point, methods/gmr/kernels.py), the numpy formulas to rounding "
                                f"(numba {numba_version()})",
            "objective": "mean over samples of (1+w)/2 sign(psi) psi^2 + (1-w)/2 psi^2, "
                         "psi = cos(grad V, xdot) (paper's form; the code sums, same optimum)",
            "samples_dropped": "samples with xdot = 0 or x = 0 (psi undefined; the code scores "
                               "them 0)",
            "energy_coordinates": "learned in x / max|x| (exact change of variables for psi)",
            "P_parametrisation": "symmetric P_l = tol I + (1 - n tol) CC^T / tr(CC^T) "
                                 "(exact feasible set of the code's eigenvalue constraints with "
                                 "upperBoundEigenValue) or tol I + CC^T; priors softmax",
            "optimizer": "L-BFGS-B with analytic gradient (the code: fmincon interior-point, "
                         "finite differences)",
            "initial_guess": "uniform priors, P_l = I/n, mu_l = 0 plus a seeded jitter of "
                             "1e-3 length scales (breaks the tie between identical components); "
                             "further restarts: the code's random guess",
            "energy_normalisation": "V divided by sum_l det P_l in data units, as learnEnergy does "
                                    "(affects only rho_form=paper)",
            "sampling": f"every {self.subsample}th sample of each demonstration for GMM and CLF",
            "hyperparameters_source": "L=1, w=1e-4, tol_mat_bias=0.1, max_iter=500, "
                                      "tol_stopping=1e-10, optimizePriors, upperBoundEigenValue, "
                                      "rho0=1, kappa0=0.1: the original demo_CLFDM_Learning; "
                                      "K=10: the Python port's LASA setting (the paper gives none)",
        }


class _WSAQF:
    """V(x) = p_0 z^T P_0 z + sum_l p_l max(0, z^T P_l (z - mu_l))^2, z = x / scale."""

    def __init__(self, priors, mus, mats, scale: float):
        self.priors = np.asarray(priors, float)  # (L+1,)
        self.mus = np.asarray(mus, float)  # (L, n), scaled coordinates
        self.mats = np.asarray(mats, float)  # (L+1, n, n), symmetric
        self.scale = float(scale)
        self.n_terms, self.n_dims = self.mats.shape[:2]
        self.stacked = self.mats.reshape(-1, self.n_dims).T  # (n, (L+1) n)
        self.Pmu = np.einsum("lij,lj->li", self.mats[1:], self.mus)  # (L, n)

    def _parts(self, X):
        Z = X / self.scale
        PZ = (Z @ self.stacked).reshape(len(Z), self.n_terms, self.n_dims)  # (N, L+1, n)
        asym = np.maximum(np.einsum("ni,nli->nl", Z, PZ[:, 1:] - self.Pmu), 0.0)  # (N, L)
        return Z, PZ, asym

    def __call__(self, X: np.ndarray) -> np.ndarray:
        Z, PZ, asym = self._parts(X)
        return self.priors[0] * np.einsum("ni,ni->n", Z, PZ[:, 0]) + asym ** 2 @ self.priors[1:]

    def grad(self, X: np.ndarray) -> np.ndarray:
        Z, PZ, asym = self._parts(X)
        g = 2 * self.priors[0] * PZ[:, 0]
        g += np.einsum("nl,nli->ni", 2 * self.priors[1:] * asym, 2 * PZ[:, 1:] - self.Pmu)
        return g / self.scale

    def hessian(self, X: np.ndarray) -> np.ndarray:
        """Hessians of V in x, shape ``(N, n, n)`` (where a ``max(0, .)`` term switches on,
        that of the side the state is on)."""
        Z, PZ, asym = self._parts(X)
        D = 2 * PZ[:, 1:] - self.Pmu  # (N, L, n): grad_z of each asymmetric term's argument
        on = (asym > 0).astype(float)
        H = np.broadcast_to(2 * self.priors[0] * self.mats[0], (len(Z), self.n_dims, self.n_dims))
        H = H + np.einsum("nl,nli,nlj->nij", 2 * self.priors[1:] * on, D, D)
        H = H + np.einsum("nl,lij->nij", 4 * self.priors[1:] * asym, self.mats[1:])
        return H / self.scale ** 2


class _EnergyProblem:
    """The CLF learning problem in flat parameters theta, with its analytic gradient.

    theta = [prior logits 1..L (logit 0 is fixed at 0), mu (L*n), the free entries of the
    lower-triangular C_l]. psi sees only the direction of grad V, so the objective is flat
    along a common shift of the logits and, with trace(P_l) = 1, along the scale of each C_l;
    fixing logit 0 and C_l[0, 0] = 1 removes those directions (the optimiser otherwise
    extrapolates along them to overflow).
    """

    def __init__(self, Z, U, n_asym, w, tol, optimize_priors, trace_one):
        self.Z, self.U = Z, U  # (N, n) scaled states, unit demonstrated velocities
        self.L, self.n = int(n_asym), Z.shape[1]
        self.w, self.tol = float(w), float(tol)
        self.optimize_priors, self.trace_one = bool(optimize_priors), bool(trace_one)
        rows, cols = np.tril_indices(self.n)
        free = slice(1, None) if self.trace_one else slice(None)  # entry (0, 0) comes first
        self.free = (rows[free], cols[free])
        self.n_logits = self.L if self.optimize_priors else 0

    def initial_guess(self, rng, random: bool) -> np.ndarray:
        L, n = self.L, self.n
        if not random:
            logits = np.zeros(L + 1)
            mus = 1e-3 * rng.standard_normal((L, n))
            chols = np.repeat(np.eye(n)[None], L + 1, axis=0)
        else:  # the code's b_initRandom recipe, in scaled coordinates
            logits = np.log(rng.uniform(0.05, 1.0, L + 1))
            spread = self.Z.std(axis=0)
            mus = rng.standard_normal((L, n)) * spread
            root = np.linalg.cholesky(np.cov(self.Z.T).reshape(n, n) + 1e-9 * np.eye(n))
            chols = np.array([np.linalg.cholesky(
                (root @ a) @ (root @ a).T + 1e-9 * np.eye(n))
                for a in rng.standard_normal((L + 1, n, n))])
            if self.trace_one:
                chols /= chols[:, :1, :1]  # same P_l, C_l[0, 0] = 1
        parts = [logits[1:] - logits[0]] if self.optimize_priors else []
        parts += [mus.ravel(), chols[:, self.free[0], self.free[1]].ravel()]
        return np.concatenate(parts)

    def _split(self, theta):
        L, n = self.L, self.n
        logits = np.zeros(L + 1)  # uniform priors unless optimised
        if self.optimize_priors:
            logits[1:] = theta[:L]
        i = self.n_logits
        mus = theta[i:i + L * n].reshape(L, n)
        i += L * n
        chols = np.zeros((L + 1, n, n))
        if self.trace_one:
            chols[:, 0, 0] = 1.0
        chols[:, self.free[0], self.free[1]] = theta[i:].reshape(L + 1, -1)
        return logits, mus, chols

    def _matrices(self, chols):
        M = chols @ np.swapaxes(chols, 1, 2)
        eye = np.eye(self.n)
        if not self.trace_one:
            return self.tol * eye + M, M, None
        tr = np.trace(M, axis1=1, axis2=2)
        return self.tol * eye + (1 - self.n * self.tol) * M / tr[:, None, None], M, tr

    def unpack(self, theta):
        logits, mus, chols = self._split(theta)
        return softmax(logits), mus, self._matrices(chols)[0]

    def objective(self, theta):
        """Mean paper objective and its gradient with respect to theta."""
        logits, mus, chols = self._split(theta)
        p = softmax(logits)
        P, M, tr = self._matrices(chols)
        Z, U, n_samples = self.Z, self.U, len(self.Z)
        L, n = self.L, self.n
        PZ = (Z @ P.reshape(-1, n).T).reshape(n_samples, L + 1, n)  # P_l z_i (P_l symmetric)
        Pmu = np.einsum("lij,lj->li", P[1:], mus)  # (L, n)
        D = 2 * PZ[:, 1:] - Pmu  # (N, L, n): direction of each asymmetric term's gradient
        v = np.einsum("ni,nli->nl", Z, PZ[:, 1:] - Pmu)  # (N, L): z^T P_l (z - mu_l)
        vp = np.maximum(v, 0.0)
        g = 2 * p[0] * PZ[:, 0] + np.einsum("nl,nli->ni", 2 * p[1:] * vp, D)
        gnorm = np.sqrt(np.einsum("ni,ni->n", g, g))
        psi = np.einsum("ni,ni->n", g, U) / gnorm
        w = self.w
        # (1+w)/2 sign(psi) psi^2 + (1-w)/2 psi^2, written per sign
        J = np.mean(np.where(psi > 0, psi ** 2, -w * psi ** 2))
        # dJ/dg per sample
        dpsi = np.where(psi > 0, 2 * psi, -2 * w * psi) / n_samples
        A = (dpsi / gnorm)[:, None] * (U - (psi / gnorm)[:, None] * g)

        # component 0: G0 = 2 p0 sum_i a_i^T P0 z_i
        gP = np.zeros_like(P)
        gP[0] = 2 * p[0] * A.T @ Z
        gp = np.zeros(L + 1)
        gp[0] = 2 * np.einsum("ni,ni->", A, PZ[:, 0])
        # components l >= 1: G_l = 2 p_l sum_i v_i^+ a_i^T P_l (2 z_i - mu_l)
        h = np.einsum("ni,nli->nl", A, D)  # (N, L)
        on = (v > 0).astype(float)
        gmu = np.zeros_like(mus)
        for l in range(L):
            c = 2 * p[l + 1]
            hz = on[:, l] * h[:, l]
            gP[l + 1] = c * ((hz[:, None] * Z).T @ (Z - mus[l])
                             + (vp[:, l, None] * A).T @ (2 * Z - mus[l]))
            gmu[l] = -c * P[l + 1] @ (hz @ Z + vp[:, l] @ A)
            gp[l + 1] = 2 * np.sum(vp[:, l] * h[:, l])
        # back through P(M) and M = C C^T
        if self.trace_one:
            inner = np.sum(gP * M, axis=(1, 2))
            H = (1 - self.n * self.tol) * (gP / tr[:, None, None]
                                           - (inner / tr ** 2)[:, None, None] * np.eye(self.n))
        else:
            H = gP
        gC = (H + np.swapaxes(H, 1, 2)) @ chols
        parts = [(p * (gp - p @ gp))[1:]] if self.optimize_priors else []
        parts += [gmu.ravel(), gC[:, self.free[0], self.free[1]].ravel()]
        return float(J), np.concatenate(parts)
