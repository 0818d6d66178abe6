"""SEDS: Stable Estimator of Dynamical Systems (Khansari-Zadeh and Billard 2011).

A Gaussian mixture on ``[x; x']`` with K components, read as a mixture of
linear systems by Gaussian mixture regression::

    x' = f(x) = sum_k h_k(x) A_k x,     A_k = Sigma_x'x,k Sigma_x,k^-1,
    h_k(x) ∝ pi_k N(x; mu_x,k, Sigma_x,k).

The offsets ``b_k = mu_x',k - A_k mu_x,k`` are zero by construction (the
means of the velocity block are tied to ``mu_x',k = A_k mu_x,k``), so the
attractor is the origin, and the paper's sufficient conditions for global
asymptotic stability are imposed: ``A_k + A_k^T`` negative definite and every
covariance positive definite. The parameters are then fitted by a
constrained optimisation of either the mean squared error of the regressed
velocities (``objective="mse"``, the SEDS toolbox default) or the negative
log-likelihood of the mixture (``"likelihood"``, the paper's first
formulation).

Following the toolbox (``SEDS_Solver`` v1.95, ``initialize_SEDS``,
``preprocess_demos``):

- demonstrations are trimmed of leading and trailing samples slower than
  ``tol_cutting`` (``preprocess_demos``; the original's demos use 1);
- the initial mixture comes from k-means + EM (here scikit-learn's
  ``GaussianMixture``), then is made feasible as ``initialize_SEDS`` does:
  covariances are reduced to their diagonals and the cross-covariance to
  ``-|diag(Sigma_x'x)|``, so each ``A_k`` starts diagonal and negative, and
  the velocity means are tied to ``A_k mu_x,k``;
- parameters: priors (here a softmax of logits; the toolbox uses sigmoids
  normalised by GMR), position means, Cholesky factors of ``Sigma_x`` (plus
  ``tol_mat_bias * I``), and ``A_k`` directly; for the likelihood also the
  Cholesky factor of the conditional covariance
  ``Sigma_x'|x = Sigma_x'x' - A_k Sigma_x A_k^T``, which with ``Sigma_x``
  and ``A_k`` gives every positive definite joint covariance;
- the stability condition, two ways (analytic gradients either way):
  ``stability="constraints"`` keeps ``A_k`` free and constrains the
  eigenvalues of ``A_k + A_k^T`` (the toolbox's ``'eigenvalue'``
  criterion), solved by SciPy's SLSQP (the toolbox uses MATLAB's fmincon
  interior point); ``stability="parametrization"`` (default) writes
  ``A_k = -(B_k B_k^T + margin/2 I) + (S_k - S_k^T)`` (lower-triangular B,
  strictly lower S), which covers exactly the matrices with
  ``A_k + A_k^T <= -margin I`` and so meets the condition for every
  parameter value, and runs unconstrained L-BFGS-B.

Why the default is the parametrisation: on LASA Angle (K = 5..7, seeds
0..2, MSE, 500 iterations, margin 1e-3) SLSQP stopped at the iteration limit in
degenerate mixtures (priors collapsing onto one component, means far from
the data), with test trajectory errors of 11-35 mm and 3 of 9 runs leaving
grid starts short of the goal ball in 30 T; L-BFGS-B over the
parametrisation reached every goal in every run. Both are kept so the
difference can be measured.

Positions and velocities are each scaled by one number (their RMS norm)
before the optimisation; an isotropic scale per block maps ``A_k`` to
``(s_v / s_x) A_k`` and so keeps ``A_k + A_k^T < 0`` exactly.

The fitted field and its Jacobian are evaluated by compiled kernels (:mod:`.kernels`,
numba, the GMR pieces CLF-DM's field uses too): an ODE solver calls them on one to a few
points at a time, where numpy's per-call dispatch dominated. ``_numpy_predict`` and
``_numpy_jacobian`` (:class:`.mixture.StackedGMR`) are the same formulas in numpy, the
kernels' reference in the tests.
"""

from __future__ import annotations

import time
import warnings
from typing import Sequence

import numpy as np
from scipy.optimize import minimize
from scipy.special import softmax

from lfdbench import (Demonstration, FitFailed, Interval, InvalidDemonstrationError, Method,
                      Options, numba_version, resolve_seed, single_threaded, validate_demos)

from .mixture import CompiledKernels, StackedGMR, compiled_kernels, logsumexp_rows

OBJECTIVES = ("mse", "likelihood")
STABILITY = ("constraints", "parametrization")
_LOG_2PI = np.log(2.0 * np.pi)


class SEDS(CompiledKernels, Method):
    """Stable Estimator of Dynamical Systems.

    Parameters
    ----------
    n_components : int
        Number K of Gaussian components.
    objective : {"mse", "likelihood"}
        What the constrained optimisation minimises (toolbox default ``"mse"``).
    subsample : int
        Keep every ``subsample``-th sample of each trimmed demonstration (and
        always its last one).
    tol_cutting : float
        Trim leading and trailing samples whose speed is at most this
        (data units per second, mm/s for LASA); 0 keeps everything.
    stability : {"constraints", "parametrization"}
        Eigenvalue constraints solved by SLSQP, or a parametrisation of
        ``A_k`` that satisfies them by construction solved by L-BFGS-B.
    stability_margin : float
        Required margin, ``eig(A_k + A_k^T) <= -stability_margin``, in the
        scaled coordinates (``A`` in units of ``s_v / s_x``, the data's own
        rate). With it ``d|x|^2/dt <= -margin |x|^2`` everywhere, so every
        rollout contracts at least at rate ``margin / 2``; the toolbox has
        no explicit margin (fmincon's constraint tolerance).
    tol_mat_bias : float
        Added to the diagonal of every optimised covariance (scaled units),
        as the toolbox's ``tol_mat_bias``.
    max_iter : int
        Iteration limit of the optimiser.
    tol : float
        Stopping tolerance of the optimiser (SLSQP ``ftol``; L-BFGS-B ``ftol``
        and ``gtol``).
    seed : int or None
        Seed of the k-means + EM initialisation. None (the default) takes the job's
        seed when run by the harness, and 0 otherwise.
    """

    name = "seds"
    display_name = "SEDS"
    one_state_as_row = True  # predict((n_dims,)) gives one row, as before its kernels
    # imported when the method runs, not at discovery: scikit-learn's EM, and the compiled
    # field (numba and its kernels, loaded once per sweep worker before it forks its jobs)
    preload = ("sklearn.mixture", f"{__package__}.kernels")
    order = 1
    version = "3"  # 2: the field compiled (kernels.py); same formulas, rounding-level differences
    # 3: compiled_field(): the rollouts on the compiled RK45 and BDF (rounding-level differences)
    reference = ("S. M. Khansari-Zadeh and A. Billard, 'Learning Stable Nonlinear Dynamical "
                 "Systems With Gaussian Mixture Models', IEEE Transactions on Robotics "
                 "27(5):943-957, 2011")
    citations = ("""@article{khansarizadeh2011seds,
  author  = {Khansari-Zadeh, S. Mohammad and Billard, Aude},
  title   = {Learning Stable Nonlinear Dynamical Systems With {Gaussian} Mixture Models},
  journal = {IEEE Transactions on Robotics},
  volume  = {27},
  number  = {5},
  pages   = {943--957},
  year    = {2011}
}""",)

    param_constraints = {
        "n_components": Interval(int, 1, None),
        "objective": Options(OBJECTIVES),
        "subsample": Interval(int, 1, None),
        "tol_cutting": Interval(float, 0, None),
        "stability": Options(STABILITY),
        "stability_margin": Interval(float, 0, None, closed="neither"),
        "tol_mat_bias": Interval(float, 0, None, closed="neither"),
        "max_iter": Interval(int, 1, None),
        "tol": Interval(float, 0, None, closed="neither"),
        "seed": [None, Interval(int, 0, None)],
    }

    def __init__(self, n_components: int = 6, objective: str = "mse", subsample: int = 10,
                 tol_cutting: float = 1.0, stability: str = "parametrization",
                 stability_margin: float = 0.05, tol_mat_bias: float = 1e-6,
                 max_iter: int = 500, tol: float = 1e-8, seed: int | None = None):
        self.n_components = n_components
        self.objective = objective
        self.subsample = subsample
        self.tol_cutting = tol_cutting
        self.stability = stability
        self.stability_margin = stability_margin
        self.tol_mat_bias = tol_mat_bias
        self.max_iter = max_iter
        self.tol = tol
        self.seed = seed

    # -- data ------------------------------------------------------------------------
    def _training_data(self, demos: list[Demonstration]) -> tuple[np.ndarray, np.ndarray]:
        """Trim and sub-sample the demonstrations.

        Returns
        -------
        X, Xdot : ndarray, shape (n_samples, n_dims)
        """
        xs, vs = [], []
        for d in demos:
            speed = np.linalg.norm(d.xdot, axis=1)
            moving = np.flatnonzero(speed > self.tol_cutting)
            if moving.size == 0:
                raise InvalidDemonstrationError(
                    f"demonstration {d.name!r} never moves faster than method.tol_cutting = "
                    f"{self.tol_cutting} (its top speed is {speed.max():.3g})")
            # as preprocess_demos: from the first fast sample to one past the last
            keep = np.arange(moving[0], min(moving[-1] + 2, d.n_steps))
            picked = keep[::int(self.subsample)]
            if picked[-1] != keep[-1]:
                picked = np.append(picked, keep[-1])
            xs.append(d.x[picked])
            vs.append(d.xdot[picked])
        return np.vstack(xs), np.vstack(vs)

    # -- learning ----------------------------------------------------------------------
    def fit(self, demos: Sequence[Demonstration]) -> "SEDS":
        """Fit the stable mixture to the demonstrations.

        Parameters
        ----------
        demos : sequence of Demonstration
            ``x`` and ``xdot`` of shape (n_steps, n_dims), in the target's
            frame (the goal is the origin).

        Raises
        ------
        InvalidDemonstrationError
            Too few samples for ``n_components`` full-covariance components.
        FitFailed
            The optimised model violates the stability conditions.
        """
        # The matrices here are tiny: BLAS and OpenMP threads only add synchronisation
        # (7x slower fits on a loaded 2-core machine), so run it single-threaded.
        with single_threaded():
            return self._fit(demos)

    def _fit(self, demos: Sequence[Demonstration]) -> "SEDS":
        start = time.perf_counter()
        self.validate_params()
        self.__dict__.pop("_kernel_args", None)
        demos = validate_demos(demos)
        X, Xd = self._training_data(demos)
        n_samples, d = X.shape
        K = int(self.n_components)
        need = K * (2 * d + 1)
        if n_samples < need:
            raise InvalidDemonstrationError(
                f"SEDS with K={K} components needs at least {need} samples ({2 * d + 1} per "
                f"component for a full covariance on [x; x'] in {2 * d} dimensions), but the "
                f"demonstrations give {n_samples} after trimming (tol_cutting={self.tol_cutting}) "
                f"and sub-sampling (subsample={self.subsample}); use fewer components, a smaller "
                "subsample step or more data")

        scale_x = float(np.sqrt(np.mean(np.sum(X ** 2, axis=1))))
        scale_v = float(np.sqrt(np.mean(np.sum(Xd ** 2, axis=1))))
        if not (scale_x > 0 and scale_v > 0):
            raise InvalidDemonstrationError("SEDS needs demonstrations that move away from the "
                                            "origin (all positions or velocities are zero)")
        Xs, Vs = X / scale_x, Xd / scale_v

        layout = _Layout(K, d, self.objective, self.stability)
        margin = float(self.stability_margin)
        eps = float(self.tol_mat_bias)
        theta0, init_info, cond_cov0 = self._initial_guess(Xs, Vs, layout, margin, eps)

        def fun(theta):
            return _objective_and_grad(theta, layout, Xs, Vs, eps, margin)

        j0 = float(fun(theta0)[0])
        t_opt = time.perf_counter()
        with np.errstate(over="ignore", under="ignore"):
            if self.stability == "constraints":
                cons = {"type": "ineq",
                        "fun": lambda th: _stability_constraints(th, layout, margin)[0],
                        "jac": lambda th: _stability_constraints(th, layout, margin)[1]}
                res = minimize(fun, theta0, jac=True, method="SLSQP", constraints=[cons],
                               options={"maxiter": int(self.max_iter), "ftol": float(self.tol)})
            else:
                res = minimize(fun, theta0, jac=True, method="L-BFGS-B",
                               options={"maxiter": int(self.max_iter), "ftol": float(self.tol),
                                        "gtol": float(self.tol)})
        t_opt = time.perf_counter() - t_opt
        theta = res.x
        j1 = float(fun(theta)[0])
        opt_info = {"library": "scipy.optimize.minimize",
                    "method": "SLSQP" if self.stability == "constraints" else "L-BFGS-B",
                    "status": int(res.status), "message": str(res.message),
                    "success": bool(res.success), "n_iter": int(getattr(res, "nit", -1)),
                    "n_fev": int(getattr(res, "nfev", -1)), "seconds": t_opt,
                    "objective_initial": j0, "objective_final": j1,
                    "objective_units": ("0.5 mean ||x'_hat - x'||^2 in scaled velocity units"
                                        if self.objective == "mse" else
                                        "mean negative log-likelihood in scaled units")}
        if not np.all(np.isfinite(theta)) or not np.isfinite(j1):
            raise FitFailed("nonfinite", "SEDS optimisation produced non-finite parameters",
                            {"optimizer": opt_info, "init": init_info})

        self._store_model(theta, layout, eps, margin, scale_x, scale_v, cond_cov0)
        check = self._verify(layout, margin, scale_x, scale_v)
        kernels = compiled_kernels()
        field = {"kernel": f"{__package__}.kernels (numba)", "numba": kernels.NUMBA_VERSION,
                 "cache": kernels.CACHE_FOLDER,
                 # once per process: a sweep worker's import, inherited by its forked jobs
                 "load_s": kernels.LOAD_SECONDS}
        self.fit_info_ = {"n_samples": int(n_samples), "n_components": K,
                          "scale_x": scale_x, "scale_v": scale_v, "init": init_info,
                          "optimizer": opt_info, "constraints": check, "field": field,
                          "seconds": time.perf_counter() - start}
        if not check["satisfied"]:
            info = dict(self.fit_info_)
            for key in [k for k in vars(self) if k.endswith("_") and not k.startswith("_")]:
                delattr(self, key)
            raise FitFailed("infeasible",
                            "SEDS stability conditions violated after optimisation: max "
                            f"eig(A_k + A_k^T) = {check['max_eig_sym_A']:.3g} 1/s, min eig "
                            f"Sigma = {check['min_eig_sigma']:.3g}", info)
        return self

    def _initial_guess(self, Xs, Vs, layout, margin, eps):
        """k-means + EM, then made feasible as ``initialize_SEDS`` does.

        Returns the packed parameters, diagnostics, and the conditional
        covariances ``Sigma_x'|x`` of the initial guess, shape (K, d, d)
        (kept for the joint covariance of the MSE model, whose velocity
        block the MSE objective does not see).
        """
        from sklearn.exceptions import ConvergenceWarning  # in `preload`: kept out of
        from sklearn.mixture import GaussianMixture  # process starts

        K, d = layout.K, layout.d
        gmm = GaussianMixture(n_components=K, covariance_type="full", init_params="kmeans",
                              n_init=1, max_iter=200, reg_covar=1e-6, random_state=resolve_seed(self.seed))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            gmm.fit(np.hstack([Xs, Vs]))
        weights, means, covs = gmm.weights_, gmm.means_, gmm.covariances_
        var_x = np.array([np.diag(c[:d, :d]) for c in covs])  # (K, d)
        var_v = np.array([np.diag(c[d:, d:]) for c in covs])
        cross = np.array([np.diag(c[d:, :d]) for c in covs])
        # A_k = -diag(|Sigma_x'x| / Sigma_x): diagonal and negative; keep it inside the margin
        a_diag = np.minimum(-np.abs(cross) / var_x, -margin)
        A0 = np.array([np.diag(a) for a in a_diag])
        cond_var = np.maximum(var_v - a_diag ** 2 * var_x, 1e-3 * var_v)
        cond_cov0 = np.array([np.diag(c) for c in cond_var])
        Lx0 = np.array([np.diag(np.sqrt(np.maximum(v - eps, 1e-12))) for v in var_x])
        Lc0 = np.array([np.diag(np.sqrt(np.maximum(c - eps, 1e-12))) for c in cond_var])
        theta0 = layout.pack(np.log(weights), means[:, :d], Lx0, A0, Lc0, margin)
        info = {"method": "k-means + EM (sklearn.mixture.GaussianMixture, full covariances, "
                          "reg_covar=1e-6), then diagonalised with A_k = -|Sigma_x'x|/Sigma_x",
                "em_converged": bool(gmm.converged_), "em_n_iter": int(gmm.n_iter_),
                "em_lower_bound": float(gmm.lower_bound_)}
        return theta0, info, cond_cov0

    def _store_model(self, theta, layout, eps, margin, scale_x, scale_v, cond_cov0):
        """Unpack the optimised parameters into physical units."""
        d = layout.d
        p = layout.unpack(theta, margin)
        sig_x = p["Lx"] @ p["Lx"].transpose(0, 2, 1) + eps * np.eye(d)
        cond = (p["Lc"] @ p["Lc"].transpose(0, 2, 1) + eps * np.eye(d)
                if self.objective == "likelihood" else cond_cov0)
        A = p["A"] * (scale_v / scale_x)
        sig_x = sig_x * scale_x ** 2
        cond = cond * scale_v ** 2
        mu_x = p["mu"] * scale_x
        self.priors_ = softmax(p["logits"])
        self.A_ = A
        self.means_ = np.hstack([mu_x, np.einsum("kij,kj->ki", A, mu_x)])
        cov = np.empty((layout.K, 2 * d, 2 * d))
        cov[:, :d, :d] = sig_x
        cov[:, d:, :d] = A @ sig_x
        cov[:, :d, d:] = cov[:, d:, :d].transpose(0, 2, 1)
        cov[:, d:, d:] = cond + A @ sig_x @ A.transpose(0, 2, 1)
        self.covariances_ = cov
        self.gmr_ = StackedGMR.from_linear(self.priors_, mu_x, A, covariances_x=sig_x)
        self.n_dims_ = d

    def _verify(self, layout, margin, scale_x, scale_v) -> dict:
        """Check the stability conditions on the stored (physical) model."""
        d = layout.d
        sym = self.A_ + self.A_.transpose(0, 2, 1)
        max_eig_sym = np.array([np.linalg.eigvalsh(s).max() for s in sym])
        min_eig_x = np.array([np.linalg.eigvalsh(c[:d, :d]).min() for c in self.covariances_])
        # eigvalsh of the joint covariance loses precision when its scales differ; also
        # report the Schur-complement block, which with Sigma_x > 0 decides definiteness
        min_eig_joint = np.array([np.linalg.eigvalsh(c).min() for c in self.covariances_])
        schur = self.covariances_[:, d:, d:] - self.A_ @ self.covariances_[:, :d, :d] @ \
            self.A_.transpose(0, 2, 1)
        min_eig_cond = np.array([np.linalg.eigvalsh(s).min() for s in schur])
        margin_phys = margin * scale_v / scale_x
        satisfied = bool(np.all(max_eig_sym < 0) and np.all(min_eig_x > 0)
                         and np.all(min_eig_cond > 0))
        return {
            "satisfied": satisfied,
            "max_eig_sym_A": float(max_eig_sym.max()),
            "max_eig_sym_A_per_component": max_eig_sym.tolist(),
            "required_max_eig_sym_A": -margin_phys,
            "margin_met": bool(np.all(max_eig_sym <= -margin_phys * (1 - 1e-6))),
            "min_eig_sigma_x_per_component": min_eig_x.tolist(),
            "min_eig_sigma": float(min_eig_joint.min()),
            "min_eig_sigma_per_component": min_eig_joint.tolist(),
            "min_eig_conditional_sigma_per_component": min_eig_cond.tolist(),
            "units": "A: 1/s; Sigma_x: mm^2 (data units); conditional Sigma: (mm/s)^2",
        }

    # -- the field ------------------------------------------------------------------------
    def predict(self, X: np.ndarray) -> np.ndarray:
        """GMR velocity ``sum_k h_k(x) A_k x``, by the compiled kernel
        (:func:`.kernels.gmr_predict`; :meth:`_numpy_predict` is the same in numpy).

        The regression CLF-DM uses too (:class:`.mixture.StackedGMR`, built from the
        ``A_k`` with ``b_k = 0``: exactly 0 at the origin).

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims) or (n_dims,)

        Returns
        -------
        ndarray, shape (n_points, n_dims)
        """
        X = self._states(X)
        kernels = compiled_kernels()
        return kernels.gmr_predict(kernels.as_states(X), *self._field_args())

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """Jacobians of :meth:`predict`, shape ``(n_points, n_dims, n_dims)``: ``sum_k h_k A_k
        + sum_k A_k x (grad h_k)^T`` (:meth:`.mixture.StackedGMR.jacobian`). The harness
        integrator's implicit fallback uses it instead of finite differences. Computed by the
        compiled kernel (:func:`.kernels.gmr_jacobian`; :meth:`_numpy_jacobian` in numpy).

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims) or (n_dims,)

        Returns
        -------
        ndarray, shape (n_points, n_dims, n_dims)
        """
        X = self._states(X)
        kernels = compiled_kernels()
        return kernels.gmr_jacobian(kernels.as_states(X), *self._field_args())

    def _numpy_predict(self, X: np.ndarray) -> np.ndarray:
        """:meth:`predict` in numpy (the reference the kernel is tested against)."""
        return self.gmr_(self._states(X))

    def _numpy_jacobian(self, X: np.ndarray) -> np.ndarray:
        """:meth:`jacobian` in numpy (the reference the kernel is tested against)."""
        return self.gmr_.jacobian(self._states(X))

    def compiled_field(self):
        """:meth:`predict` and :meth:`jacobian` as compiled functions
        (:func:`.kernels.gmr_compiled_field`), for the integrator's compiled RK45 and BDF."""
        self._check_fitted()
        return compiled_kernels().gmr_compiled_field(self._field_args())

    def _field_args(self) -> tuple:
        """The compiled kernels' arguments after the states: the fitted GMR's arrays (copied
        once per fit into the kernels' layout, and not pickled)."""
        return self._kernel_arrays((self.gmr_,),
                                   lambda: compiled_kernels().gmr_arrays(self.gmr_))

    def choices(self) -> dict:
        return {
            "n_components": int(self.n_components),
            "objective": {"mse": "mean squared error of the GMR velocity (toolbox default)",
                          "likelihood": "negative log-likelihood of the joint mixture"}.get(
                              self.objective, self.objective),
            "attractor": "origin, by construction: mu_x',k = A_k mu_x,k (b_k = 0)",
            "preprocessing": f"trim samples with speed <= tol_cutting={self.tol_cutting} at both "
                             f"ends (preprocess_demos); keep every {self.subsample}-th sample and "
                             "the last; velocities as given by the task",
            "scaling": "positions / RMS |x|, velocities / RMS |x'| (isotropic per block; keeps "
                       "A_k + A_k^T < 0)",
            "initialisation": "sklearn GaussianMixture (k-means init, 1 run, EM, full covariances, "
                              f"reg_covar 1e-6, seed {resolve_seed(self.seed)}); covariances diagonalised and "
                              "A_k = -diag(|Sigma_x'x|/Sigma_x) as initialize_SEDS",
            "parametrisation": "priors = softmax(logits); mu_x; Sigma_x = L L^T + tol_mat_bias I; "
                               + ("A_k free with eigenvalue constraints"
                                  if self.stability == "constraints" else
                                  "A_k = -(B B^T + margin/2 I) + (S - S^T)")
                               + ("; Sigma_x'|x = Lc Lc^T + tol_mat_bias I"
                                  if self.objective == "likelihood" else
                                  "; Sigma_x'|x fixed at its initial value (MSE ignores it)"),
            "constraints": f"eig(A_k + A_k^T) <= -{self.stability_margin} (scaled units), "
                           "covariances positive definite by the Cholesky parametrisation",
            "optimizer": (f"scipy SLSQP, analytic gradients, maxiter {self.max_iter}, ftol "
                          f"{self.tol}" if self.stability == "constraints" else
                          f"scipy L-BFGS-B, analytic gradients, maxiter {self.max_iter}, "
                          f"ftol=gtol={self.tol}"),
            "tol_mat_bias": self.tol_mat_bias,
            "prediction": "GMR x' = sum_k h_k(x) A_k x, responsibilities from log-densities "
                          "shifted by their maximum; predict and jacobian by compiled numba "
                          "kernels (one loop per point, methods/gmr/kernels.py), the numpy "
                          f"formulas to rounding (numba {numba_version()})",
        }


class _Layout:
    """Where each parameter block sits in the packed vector (scaled units).

    Blocks, in order: ``logits`` (K,), ``mu`` (K, d), ``Lx`` lower-triangular
    (K, d(d+1)/2), then either ``A`` (K, d, d) or ``B`` lower-triangular
    (K, d(d+1)/2) and ``S`` strictly lower (K, d(d-1)/2), then, for the
    likelihood, ``Lc`` lower-triangular (K, d(d+1)/2).
    """

    def __init__(self, K: int, d: int, objective: str, stability: str):
        self.K, self.d = K, d
        self.likelihood = objective == "likelihood"
        self.parametrized = stability == "parametrization"
        self.tril = np.tril_indices(d)
        self.strict = np.tril_indices(d, -1)
        n_tri, n_strict = len(self.tril[0]), len(self.strict[0])
        sizes = [("logits", K), ("mu", K * d), ("Lx", K * n_tri)]
        if self.parametrized:
            sizes += [("B", K * n_tri), ("S", K * n_strict)]
        else:
            sizes += [("A", K * d * d)]
        if self.likelihood:
            sizes += [("Lc", K * n_tri)]
        self.slices, offset = {}, 0
        for key, n in sizes:
            self.slices[key] = slice(offset, offset + n)
            offset += n
        self.size = offset

    def _lower(self, flat, K, idx):
        out = np.zeros((K, self.d, self.d))
        out[:, idx[0], idx[1]] = flat.reshape(K, -1)
        return out

    def unpack(self, theta: np.ndarray, margin: float) -> dict:
        K, d = self.K, self.d
        p = {"logits": theta[self.slices["logits"]],
             "mu": theta[self.slices["mu"]].reshape(K, d),
             "Lx": self._lower(theta[self.slices["Lx"]], K, self.tril)}
        if self.parametrized:
            B = self._lower(theta[self.slices["B"]], K, self.tril)
            S = self._lower(theta[self.slices["S"]], K, self.strict)
            p["B"] = B
            p["A"] = -(B @ B.transpose(0, 2, 1) + 0.5 * margin * np.eye(d)) + (S - S.transpose(0, 2, 1))
        else:
            p["A"] = theta[self.slices["A"]].reshape(K, d, d)
        if self.likelihood:
            p["Lc"] = self._lower(theta[self.slices["Lc"]], K, self.tril)
        return p

    def pack(self, log_weights, mu, Lx, A, Lc, margin) -> np.ndarray:
        """Inverse of :meth:`unpack` (for ``A`` in the parametrisation: via a Cholesky factor)."""
        theta = np.zeros(self.size)
        theta[self.slices["logits"]] = log_weights
        theta[self.slices["mu"]] = mu.ravel()
        theta[self.slices["Lx"]] = Lx[:, self.tril[0], self.tril[1]].ravel()
        if self.parametrized:
            sym = -(A + A.transpose(0, 2, 1)) / 2 - 0.5 * margin * np.eye(self.d)
            B = np.linalg.cholesky(sym + 1e-12 * np.eye(self.d))
            skew = (A - A.transpose(0, 2, 1)) / 2
            theta[self.slices["B"]] = B[:, self.tril[0], self.tril[1]].ravel()
            theta[self.slices["S"]] = skew[:, self.strict[0], self.strict[1]].ravel()
        else:
            theta[self.slices["A"]] = A.ravel()
        if self.likelihood:
            theta[self.slices["Lc"]] = Lc[:, self.tril[0], self.tril[1]].ravel()
        return theta

    def pack_grad(self, g: dict, p: dict) -> np.ndarray:
        """Pack gradients w.r.t. logits, mu, Sigma_x, A (and Sigma_c) into the vector's layout.

        ``g["Sx"]`` and ``g["Sc"]`` are symmetric gradients w.r.t. the
        covariances; they are mapped to the Cholesky factors by
        ``dJ/dL = 2 G L`` (lower part).
        """
        out = np.zeros(self.size)
        out[self.slices["logits"]] = g["logits"]
        out[self.slices["mu"]] = g["mu"].ravel()
        dLx = 2.0 * g["Sx"] @ p["Lx"]
        out[self.slices["Lx"]] = dLx[:, self.tril[0], self.tril[1]].ravel()
        GA = g["A"]
        if self.parametrized:
            dB = -(GA + GA.transpose(0, 2, 1)) @ p["B"]
            dS = GA - GA.transpose(0, 2, 1)
            out[self.slices["B"]] = dB[:, self.tril[0], self.tril[1]].ravel()
            out[self.slices["S"]] = dS[:, self.strict[0], self.strict[1]].ravel()
        else:
            out[self.slices["A"]] = GA.ravel()
        if self.likelihood:
            dLc = 2.0 * g["Sc"] @ p["Lc"]
            out[self.slices["Lc"]] = dLc[:, self.tril[0], self.tril[1]].ravel()
        return out


def _gaussian_terms(L: np.ndarray, eps: float, R: np.ndarray):
    """Log-density pieces of N(r; 0, L L^T + eps I) for residuals R (n, K, d).

    Returns the precision-weighted residuals ``P r`` (n, K, d), the log-densities
    (n, K) and the precisions (K, d, d).
    """
    d = L.shape[1]
    cov = L @ L.transpose(0, 2, 1) + eps * np.eye(d)
    prec = np.linalg.inv(cov)
    _, logdet = np.linalg.slogdet(cov)
    PR = np.einsum("kij,nkj->nki", prec, R)
    logpdf = -0.5 * np.sum(R * PR, axis=2) - 0.5 * logdet[None, :] - 0.5 * d * _LOG_2PI
    return PR, logpdf, prec


def _cov_grad(G: np.ndarray, PR: np.ndarray, prec: np.ndarray) -> np.ndarray:
    """dJ/dSigma_k = 1/2 sum_n G_nk (P r r^T P - P) for dJ/dlogpdf_nk = G_nk; (K, d, d)."""
    outer = np.einsum("nk,nki,nkj->kij", G, PR, PR)
    return 0.5 * (outer - G.sum(axis=0)[:, None, None] * prec)


def _objective_and_grad(theta, layout: _Layout, X, V, eps, margin):
    """SEDS objective and its analytic gradient (scaled units).

    Parameters
    ----------
    X, V : ndarray, shape (n_samples, d)
        Scaled positions and velocities.

    Returns
    -------
    J : float
    grad : ndarray, shape (layout.size,)
    """
    n = X.shape[0]
    p = layout.unpack(theta, margin)
    log_pi = p["logits"] - logsumexp_rows(p["logits"][None, :])[0]
    U = X[:, None, :] - p["mu"][None]  # (n, K, d)
    PU, log_nx, prec_x = _gaussian_terms(p["Lx"], eps, U)
    ell = log_pi[None, :] + log_nx  # (n, K): log pi_k N(x; mu_k, Sigma_x,k)
    Y = np.einsum("kij,nj->nki", p["A"], X)  # A_k x, (n, K, d)
    g = {}
    if not layout.likelihood:
        log_h = ell - logsumexp_rows(ell)[:, None]
        h = np.exp(log_h)
        yhat = np.einsum("nk,nki->ni", h, Y)
        r = yhat - V
        J = 0.5 * np.sum(r * r) / n
        # dJ/d ell_nk = h_nk r_n . (A_k x_n - yhat_n) / n
        G = h * np.einsum("ni,nki->nk", r, Y - yhat[:, None, :]) / n
        g["A"] = np.einsum("nk,ni,nj->kij", h, r, X) / n
    else:
        E = V[:, None, :] - Y  # x' - A_k x
        PE, log_nc, prec_c = _gaussian_terms(p["Lc"], eps, E)
        ell_joint = ell + log_nc
        lse = logsumexp_rows(ell_joint)
        J = -np.mean(lse)
        G = -np.exp(ell_joint - lse[:, None]) / n  # dJ/d ell_nk (same for the x' part)
        g["A"] = np.einsum("nk,nki,nj->kij", G, PE, X)
        g["Sc"] = _cov_grad(G, PE, prec_c)
    pi = np.exp(log_pi)
    g["logits"] = G.sum(axis=0) - pi * G.sum()
    g["mu"] = np.einsum("nk,nki->ki", G, PU)
    g["Sx"] = _cov_grad(G, PU, prec_x)
    return float(J), layout.pack_grad(g, p)


def _stability_constraints(theta, layout: _Layout, margin):
    """``-eig(A_k + A_k^T) - margin >= 0`` for every k and eigenvalue, with the Jacobian.

    Returns
    -------
    c : ndarray, shape (K * d,)
    jac : ndarray, shape (K * d, layout.size)
        d lambda_i / dA = 2 v_i v_i^T (simple eigenvalues).
    """
    K, d = layout.K, layout.d
    A = theta[layout.slices["A"]].reshape(K, d, d)
    lam, vec = np.linalg.eigh(A + A.transpose(0, 2, 1))  # (K, d), (K, d, d) columns
    c = (-lam - margin).ravel()
    jac = np.zeros((K * d, layout.size))
    start = layout.slices["A"].start
    for k in range(K):
        for i in range(d):
            v = vec[k, :, i]
            jac[k * d + i, start + k * d * d:start + (k + 1) * d * d] = -2.0 * np.outer(v, v).ravel()
    return c, jac
