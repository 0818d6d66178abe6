"""The VF-P and CVF-P estimators: one polynomial field, fitted with or without contraction.

El Khadir, Varley and Sindhwani, "Teleoperator Imitation with Continuous-time
Safety" (RSS 2019), Sections III-IV. :class:`PolynomialVectorField` fits
``f(x) = L g(x / L)`` (:mod:`.field`) to piecewise-polynomial paths of the
demonstrations (:mod:`.paths`) by the loss of :mod:`.loss`:

- :class:`VFP` is it with the constraint off: least squares on the loss factor;
- :class:`CVFP` adds ``-sym(M J_f(x_p(t))) - tau M`` positive semidefinite on
  every demonstration path, which on an interval is exactly a sum-of-squares
  condition (Dette-Studden), solved as the conic program of :mod:`.sos` and
  checked independently of the solver (:mod:`.certificate`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from lfdbench import (Boolean, Check, ConfigError, Demonstration, FitFailed, Interval, Mapping,
                      Method, Options, Polynomial, String, single_threaded, validate_demos)

from . import lyapunov, sos, tube
from .basis import MonomialBasis
from .certificate import (RATE_TOLERANCE, TUBE_POINTS_PER_PATH, check_interval_certificate,
                          contraction_certificate)
from .contraction import (contraction_maps, contraction_maps_at, contraction_matrices,
                          path_degree_bound, path_vertices)
from .field import PolynomialField
from .loss import WHITENING_FLOOR, QuadraticLoss
from .paths import MAX_PIECES, fit_demo_path


def _symmetric_positive_definite(value) -> bool:
    M = np.asarray(value, dtype=float)
    return (M.ndim == 2 and M.shape[0] == M.shape[1] and bool(np.all(np.isfinite(M)))
            and np.allclose(M, M.T) and np.linalg.eigvalsh(M)[0] > 0)


#: the parameters VF-P and CVF-P share
PATH_AND_FIELD_CONSTRAINTS = {
    "degree": Interval(int, 0, None),
    "path_degree": Interval(int, 1, None),
    "path_pieces": [None, Interval(int, 1, None)],
    "path_tol": Interval(float, 0, None, closed="neither"),
    "goal_equilibrium": Boolean(),
    "ridge": Interval(float, 0, None),
}


#: the largest contraction program, in field coefficients, that is measured to solve: 7-D degree
#: 4 (2303 coefficients) solves and certifies with Clarabel in 10-20 s; 7-D degree 5 (5537)
#: ends in Clarabel's NumericalError after about a minute (2-core Intel Xeon, 2026-12-15)
MAX_SOS_COEFFICIENTS = 2500


class PolynomialVectorField(Method):
    """A polynomial field fitted to piecewise-polynomial paths; CVF-P if ``contracting``.

    Subclasses list their parameters in ``__init__``; those this base reads
    and a subclass may lack (``tau``, ``metric``, ``solver``, ...) have the
    VF-P meaning of "no constraint".
    """

    contracting: ClassVar[bool] = False
    #: VF-P's and CVF-P's: 2 hands the polynomial's Jacobian to the stiff fallback (BDF),
    #: which used finite differences (counted toward its evaluation budget) in 1
    version: ClassVar[str] = "2"
    #: where the constrained matrix is affine along each piece (SOS degree <= 1), impose it at
    #: the pieces' shared end points (:func:`.sos.build_vertex_program`), the same feasible set
    #: as the Dette-Studden form; False builds the Gram form anyway (benchmarks compare them).
    #: Not with SCS: a first-order solver's residual then lands in the PSD blocks themselves,
    #: and on the iiwa_fig6 data 2500 iterations certify 0.0992 < tau = 0.1 (Gram form: 0.1006)
    _vertex_form: ClassVar[bool] = True
    reference = ("B. El Khadir, J. Varley, V. Sindhwani, 'Teleoperator Imitation with "
                 "Continuous-time Safety', Robotics: Science and Systems (RSS), 2019")
    citations = ("""@inproceedings{elkhadir2019teleoperator,
  author    = {El Khadir, Bachir and Varley, Jake and Sindhwani, Vikas},
  title     = {Teleoperator Imitation with Continuous-time Safety},
  booktitle = {Robotics: Science and Systems (RSS)},
  year      = {2019}
}""",)

    # -- parameters -------------------------------------------------------
    def validate_params(self) -> "PolynomialVectorField":
        """The declared constraints, then those that tie parameters together."""
        super().validate_params()
        if self.degree == 0 and self.goal_equilibrium:
            raise ConfigError("method.degree must be >= 1 when goal_equilibrium is true "
                              "(degree 0 leaves no coefficients: f = 0), got 0")
        if self.contracting:
            sos.resolve_solver(self.solver, self.formulation)  # installed, and in that formulation
        return self

    def _tau(self) -> float:
        return float(getattr(self, "tau", 0.0)) if self.contracting else 0.0

    def _metric(self, n: int) -> np.ndarray:
        M = getattr(self, "metric", None)
        if M is None:
            return np.eye(n)
        M = np.array(M, dtype=float)
        if M.shape != (n, n):
            raise ConfigError(f"method.metric must be a {n}x{n} matrix for {n}-D "
                              f"demonstrations, got shape {M.shape}")
        return M

    # -- fitting ----------------------------------------------------------
    def fit(self, demos: Sequence[Demonstration]) -> "PolynomialVectorField":
        """Fit the field; raise :class:`lfdbench.errors.FitFailed` if the solve fails.

        Parameters
        ----------
        demos : sequence of Demonstration
            ``t`` (n_steps,), ``x``, ``xdot`` (n_steps, n_dims), in data units.
        """
        # one thread for every pool (numpy's BLAS, SCS's own OpenBLAS): their thread counts
        # change the rounding, which a large or iteration-limited program amplifies
        with single_threaded():
            return self._fit(demos)

    def _fit(self, demos: Sequence[Demonstration]) -> "PolynomialVectorField":
        t_start = time.perf_counter()
        self.validate_params()
        demos = validate_demos(demos)
        n = demos[0].n_dims
        metric, tau = self._metric(n), self._tau()
        # uniform scale to unit extent: conditioning only, undone in predict (J is invariant)
        scale = float(max(np.abs(d.x).max() for d in demos)) or 1.0
        tol = self.path_tol * scale
        fitted = [fit_demo_path(d, self.path_degree, self.path_pieces, tol) for d in demos]
        paths = [p for p, _ in fitted]
        scaled = [p.scaled(1.0 / scale) for p in paths]
        basis = MonomialBasis.of_degree(n, self.degree, include_constant=not self.goal_equilibrium)
        if self.contracting:
            self._refuse_oversized(basis.n_terms * n, n)
        data_loss = QuadraticLoss.from_paths(basis, scaled)
        loss = data_loss.with_ridge(self.ridge)
        t_setup = time.perf_counter()
        info: dict[str, Any] = {
            "scale": scale, "n_terms": basis.n_terms, "n_coefficients": basis.n_terms * n,
            "paths": [i for _, i in fitted],
            "path_max_error": max(i["max_error"] for _, i in fitted),
            "n_pieces": int(sum(p.n_pieces for p in paths)), "loss_quadrature_nodes": loss.n_nodes}
        self.fit_info_ = info
        grams = None
        self.decrease_ = self._decrease_setup(demos, scale)
        if self.decrease_ is not None:
            info["decrease"] = {k: v for k, v in self.decrease_.items() if k != "form"}
        if self.contracting:
            coef, grams, solve_info = self._solve_sos(basis, scaled, loss, metric,
                                                      (1.0 + self.tau_margin) * tau,
                                                      self._tube_radius(), scale)
        else:
            t0 = time.perf_counter()
            coef, solve_info = loss.least_squares()
            solve_info.update(status="optimal", solve_s=time.perf_counter() - t0)
        info["solve"] = solve_info
        t_solved = time.perf_counter()
        field = PolynomialField(basis.exponents, coef, scale)
        sq = data_loss.value(coef) * scale ** 2  # mm^2/s on LASA; without the ridge term
        info.update(loss=sq, rms_velocity_error_path=float(np.sqrt(sq / loss.duration)),
                    coef_max_abs=float(np.abs(coef).max()))
        self.field_ = field
        self.paths_ = paths
        self.metric_ = metric
        self.grams_ = grams
        info["certificate"] = self.certify(demos)
        t_end = time.perf_counter()
        info["times"] = {"setup_s": t_setup - t_start, "solve_s": t_solved - t_setup,
                         "certificate_s": t_end - t_solved, "total_s": t_end - t_start}
        decrease_check = info["certificate"].get("decrease_certified")
        if decrease_check is not None and not decrease_check["verified"]:
            raise FitFailed("certificate_failed",
                            f"the decrease condition's independent check fails: certified "
                            f"rate {decrease_check.get('certified_rate')} < lyapunov_rate = "
                            f"{self.decrease_['rate']} (smallest Gram eigenvalue "
                            f"{decrease_check.get('gram_min_eig'):.3g}, identity residual "
                            f"{decrease_check.get('identity_residual_rel', float('nan')):.3g} "
                            f"relative; solver status {solve_info['status']!r})", info)
        if self.contracting and not info["certificate"]["verified"]:
            cert = info["certificate"]
            if solve_info["status"] != "optimal":
                raise FitFailed("solver_inaccurate",
                                f"{solve_info['solver']} stopped with status "
                                f"{solve_info['status']!r} ({solve_info.get('solver_status')}) "
                                f"after {solve_info.get('iterations')} iterations, and its "
                                f"solution certifies rate {cert.get('certified_rate')} < tau = "
                                f"{tau} (max sampled eigenvalue {cert['max_eig_path']:.3g})", info)
            raise FitFailed("certificate_failed",
                            f"the solver said {solve_info['status']!r} but the independent check "
                            f"certifies rate {cert.get('certified_rate')} < tau = {tau} "
                            f"(max sampled eigenvalue {cert['max_eig_path']:.3g})", info)
        return self

    def _refuse_oversized(self, n_coefficients: int, n_dims: int):
        """Stop at once, saying which degrees suit this dimension, rather than after minutes
        of a solve that ends in a numerical error."""
        if n_coefficients <= MAX_SOS_COEFFICIENTS:
            return
        fits = [d for d in range(1, self.degree) if n_dims * (MonomialBasis.of_degree(
            n_dims, d, include_constant=not self.goal_equilibrium).n_terms) <= MAX_SOS_COEFFICIENTS]
        raise FitFailed(
            "too_large", f"degree {self.degree} in {n_dims}-D has {n_coefficients} field "
            f"coefficients, more than the {MAX_SOS_COEFFICIENTS} the exact SOS program is "
            f"measured to solve; in {n_dims}-D use method.degree<={max(fits, default=1)} "
            "(iiwa_fig6 uses 2; 7-D degree 4 with method.ridge=1e-6 solves in 10-20 s)",
            {"n_coefficients": n_coefficients})

    def _decrease_setup(self, demos, scale: float) -> dict | None:
        """``V``'s matrix, the region's level and the form of the decrease condition, or None."""
        choice = getattr(self, "lyapunov", None) if self.contracting else None
        if choice is None:
            return None
        if not self.goal_equilibrium:
            raise ConfigError("method.lyapunov needs goal_equilibrium: true (V decreases to "
                              "the goal at the origin, which must be an equilibrium)")
        n = demos[0].n_dims
        X = np.vstack([d.x for d in demos]) / scale
        if choice == "identity":
            P, estimate = np.eye(n), None
        else:
            P, estimate = lyapunov.demonstration_metric(demos, scale)
        level = lyapunov.region_level(P, X.min(axis=0), X.max(axis=0))
        rate = float(self.lyapunov_rate)
        return {"lyapunov": choice, "P": P.tolist(), "level": level, "rate": rate,
                "solved_rate": (1.0 + lyapunov.RATE_MARGIN) * rate,
                "box_margin": lyapunov.BOX_MARGIN, "P_estimate": estimate,
                "form": lyapunov.decrease_form(self.degree, n)}

    def _tube_radius(self) -> float | None:
        """The certified tube's radius (data units), or None for the curve program."""
        radius = getattr(self, "tube_radius", None) if self.contracting else None
        return None if radius is None else float(radius)

    def _solve_sos(self, basis, paths, loss, metric, tau, tube_radius=None, scale=1.0):
        """The SOS program: loss factor + one SOS constraint per path piece.

        The constraint is the Dette-Studden form on the piece (``tube_radius``
        None) or the tube form of :mod:`.tube` on the piece and every
        ``|delta| <= tube_radius`` (data units; ``scale`` turns them into the
        scaled units of ``paths``).
        """
        n = basis.n_dims
        name, formulation = sos.resolve_solver(self.solver, self.formulation)
        degree = path_degree_bound(self.degree, self.path_degree)
        t0 = time.perf_counter()
        vertex_ends = None
        if tube_radius is None and degree <= 1 and self._vertex_form and name != "SCS":
            # affine along each piece: PSD at the pieces' end points, shared by neighbours
            form = sos.interval_sos_form(degree, n)
            vertices, vertex_ends = path_vertices(paths, constant=degree == 0)
            maps, offset = contraction_maps_at(basis, vertices[None], metric, tau)
            maps, offset = maps.reshape(len(vertices), -1, maps.shape[-1]), offset.reshape(
                len(vertices), -1)
            form_info = {"sos_form": f"{form.kind}, vertex", "n_vertices": int(len(vertices))}
        elif tube_radius is None:
            form = sos.interval_sos_form(degree, n)
            maps, offset = contraction_maps(basis, paths, metric, tau, form.nodes)
            form_info = {"sos_form": form.kind}
        else:
            form = tube.tube_sos_form(degree, n)
            X = tube.tube_points(paths, form, tube_radius / scale, form.grid)
            maps, offset = contraction_maps_at(basis, X, metric, tau)
            n_pieces, n_grid = X.shape[:2]
            maps = form.project(maps.reshape(n_pieces, n_grid, -1)).reshape(
                n_pieces, -1, maps.shape[-1])
            offset = form.project(offset.reshape(n_pieces, n_grid, -1)).reshape(n_pieces, -1)
            form_info = {"sos_form": "tube", "tube_radius": tube_radius,
                         "gram_degrees": list(form.gram_degrees),
                         "identity_terms": int(len(form.identity_exponents))}
        T = loss.whitening()
        maps = maps @ np.kron(T, np.eye(n))
        P, q, const = loss.transformed(T).conic_objective()
        triangle = sos.SVEC_TRIANGLE.get(name, "upper")
        if vertex_ends is None:
            program = sos.build_program(P, q, maps, offset, form, triangle=triangle,
                                        loss_constant=const)
        else:
            program = sos.build_vertex_program(P, q, maps, offset, n, triangle=triangle,
                                               loss_constant=const)
        decrease = getattr(self, "decrease_", None)
        if decrease is not None:
            dform, PV = decrease["form"], np.array(decrease["P"])
            dmaps, doffset = lyapunov.decrease_maps(basis.exponents, PV, decrease["solved_rate"],
                                                    dform)
            program = sos.append_constraint(
                program, dmaps @ np.kron(T, np.eye(n)), doffset,
                lyapunov.gram_maps(dform, PV, decrease["level"], program.triangle),
                dform.block_sizes)
            form_info["decrease_gram_block_sizes"] = list(dform.block_sizes)
        build_s = time.perf_counter() - t0
        result = sos.solve_program(program, name, self.solver_options, formulation)
        info = {**result.info, "build_s": build_s, "sos_degree": form.degree, **form_info,
                "gram_block_sizes": list(form.block_sizes),
                **program.size_info()}
        # An inaccurate solution (an iteration limit) is kept for the independent check: fit
        # accepts it only if the certificate verifies, and fails it as solver_inaccurate if not.
        if result.status not in ("optimal", "optimal_inaccurate") or result.x is None:
            kind = {"infeasible": "infeasible", "infeasible_inaccurate": "infeasible",
                    "optimal_inaccurate": "solver_inaccurate", "unbounded": "unbounded",
                    "unbounded_inaccurate": "unbounded", "user_limit": "solver_limit"
                    }.get(result.status, "solver_error")
            self.fit_info_["solve"] = info
            raise FitFailed(kind, f"{name} returned status {result.status!r} "
                            f"({info.get('solver_status')}) after {info.get('iterations')} "
                            "iterations", self.fit_info_)
        coef = T @ result.x[:program.n_coef].reshape(basis.n_terms, n)
        blocks = sos.unpack_grams(program, result.x)
        self.decrease_grams_ = None
        if decrease is not None:
            k = len(decrease["form"].block_sizes)
            blocks, self.decrease_grams_ = blocks[:-k], blocks[-k:]
        per = len(form.block_sizes)
        if vertex_ends is None:
            grams = [blocks[i:i + per] for i in range(0, len(blocks), per)]
        elif degree == 0:  # P(u) = V
            grams = [[blocks[0]] for _ in vertex_ends]
        else:  # P(u) = (1 + u) V + (1 - u) W with V = P(1) / 2, W = P(-1) / 2
            grams = [[0.5 * blocks[end], 0.5 * blocks[start]] for start, end in vertex_ends]
        return coef, grams, info

    def certify(self, demos: Sequence[Demonstration], field: PolynomialField | None = None,
                grams: list | None = None, decrease_grams: list | None = None) -> dict:
        """Check the fitted model's contraction independently of the solver.

        Parameters
        ----------
        demos : sequence of Demonstration
            The training demonstrations (their raw samples are checked too).
        field, grams, decrease_grams : optional
            Substitutes for ``field_``, ``grams_`` and ``decrease_grams_`` (e.g. a
            perturbed solution, to see the check reject it).

        Returns
        -------
        dict
            See :func:`contraction_certificate`; ``verified`` is True only for a
            contracting model whose SOS certificate holds.
        """
        self._check_fitted()
        field = self.field_ if field is None else field
        grams = self.grams_ if grams is None else grams
        metric, tau = self.metric_, self._tau()
        radius = self._tube_radius()
        sos_check, solved = None, tau
        if self.contracting and grams is not None:
            # the Gram matrices certify the rate the program asked for
            solved = (1.0 + self.tau_margin) * tau
            degree = path_degree_bound(field.degree, max(p.degree for p in self.paths_))
            if radius is None:
                form = sos.interval_sos_form(degree, field.n_dims)
                sos_check = check_interval_certificate(
                    form, grams,
                    lambda u: self._constraint_values(field, self.paths_, metric, solved, u))
            else:
                # a tube certificate holds on the paths too (delta = 0)
                form = tube.tube_sos_form(degree, field.n_dims)
                sos_check = tube.check_tube_certificate(
                    form, grams,
                    lambda Z: self._tube_constraint_values(field, self.paths_, metric, solved,
                                                           radius, form, Z))
        out = contraction_certificate(field, self.paths_, validate_demos(demos), metric, tau,
                                      required=self.contracting, sos_check=sos_check,
                                      sos_tau=solved)
        if radius is not None:
            out["tube_certified"] = self._tube_check(field, out, metric, tau, radius)
            out["verified"] = bool(out["verified"] and out["tube_certified"]["verified"])
        decrease = getattr(self, "decrease_", None)
        if decrease is not None:
            dgrams = self.decrease_grams_ if decrease_grams is None else decrease_grams
            out["decrease_certified"] = self._decrease_check(field, decrease, dgrams)
            out["verified"] = bool(out["verified"] and out["decrease_certified"]["verified"])
        return out

    @staticmethod
    def _decrease_check(field, decrease, grams) -> dict:
        """The decrease condition's verdict on its region (:mod:`.lyapunov`)."""
        if grams is None:
            return {"verified": False, "reason": "no Gram matrices"}
        scale = field.scale

        def g(X):  # the field in scaled units
            return field(X * scale) / scale

        return lyapunov.check_decrease_certificate(
            g, decrease["form"], grams, np.array(decrease["P"]), decrease["level"],
            decrease["solved_rate"], required_rate=decrease["rate"],
            rate_tolerance=RATE_TOLERANCE)

    def _tube_check(self, field, out, metric, tau, radius) -> dict:
        """The tube's own verdict: its SOS bound, and eigenvalues sampled on random tube points."""
        sampled = tube.sampled_tube_eigenvalues(field, self.paths_, metric, tau, radius)
        certified = out.get("certified_rate")
        return {"radius": radius, "certified_rate": certified,
                "max_eig_sampled": sampled["max_eig"], "n_sampled_points": sampled["n_points"],
                "verified": bool(certified is not None and
                                 certified >= (1.0 - RATE_TOLERANCE) * tau and
                                 sampled["max_eig"] <= RATE_TOLERANCE * tau)}

    @staticmethod
    def _tube_constraint_values(field, paths, metric, tau, radius, form, Z):
        """``-sym(M J_f(x_p(u) + radius e)) - tau M`` at ``Z = (u, e)``: (P, len(Z), n, n)."""
        x = tube.tube_points(paths, form, radius, Z)
        n = x.shape[-1]
        J = field.jacobian(x.reshape(-1, n))
        return -contraction_matrices(J, metric, tau).reshape(x.shape[0], len(Z), n, n)

    @staticmethod
    def _constraint_values(field, paths, metric, tau, u):
        """``-sym(M J_f(x_p(u))) - tau M`` on every piece, from the field: (P, len(u), n, n)."""
        x = np.concatenate([p.local(u)[0] for p in paths])
        n = x.shape[-1]
        J = field.jacobian(x.reshape(-1, n))
        return -contraction_matrices(J, metric, tau).reshape(x.shape[0], len(u), n, n)

    def _formulation_used(self) -> str:
        try:
            return sos.resolve_solver(self.solver, self.formulation)[1]
        except ConfigError as exc:  # reported by fit; choices() only describes
            return f"invalid: {exc}"

    # -- using the model --------------------------------------------------
    def predict(self, X: np.ndarray) -> np.ndarray:
        """Velocities ``(N, n_dims)`` at states ``(N, n_dims)``."""
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, float))
        return self.field_(X)

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """Jacobians ``d f_a / d x_b``, ``(N, n_dims, n_dims)``, at states ``(N, n_dims)``:
        the polynomial's own derivative, which the integrator's stiff fallback (BDF) uses
        instead of finite differences."""
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, float))
        return self.field_.jacobian(X)

    def polynomial(self) -> Polynomial:
        """The fitted field as a :class:`lfdbench.Polynomial` (``scale * C^T z(x / scale)``),
        which the integrator runs compiled."""
        self._check_fitted()
        f = self.field_
        return Polynomial(f.exponents, f.coef, input_scale=f.scale, output_scale=f.scale)

    def write_figures(self, demos: Sequence[Demonstration], folder) -> list[Path]:
        """``field.png`` (:func:`.plots.plot_field`) for a 2-D field; none otherwise."""
        self._check_fitted()
        if self.field_.n_dims != 2:
            return []
        from .plots import plot_field

        return [Path(plot_field(self, demos, Path(folder) / "field.png"))]

    def choices(self) -> dict[str, Any]:
        info = getattr(self, "fit_info_", {}) or {}
        out = {
            "data_scaling": "uniform: x / L with L = max |x_i| over the training samples "
                            "(time not rescaled; undone in predict)",
            "scale_L": info.get("scale"),
            "field_basis": "monomials of degree <= degree, graded order" +
                           (", no constant term (f(0) = 0)" if self.goal_equilibrium else ""),
            "goal_equilibrium": bool(self.goal_equilibrium),
            "path_model": f"least-squares spline of degree {self.path_degree} (scipy "
                          "make_lsq_spline, continuity C^(degree-1)); each piece in Chebyshev "
                          "form on u in [-1, 1], t = t_k + h_k (u + 1) / 2 (time not rescaled)",
            "path_pieces": self.path_pieces if self.path_pieces is not None else
            "adaptive: halve in time every piece whose max position error exceeds "
            f"path_tol * L = {self.path_tol} L (at most {MAX_PIECES} pieces)",
            "path_pieces_used": [p["n_pieces"] for p in info.get("paths", [])] or None,
            "loss": "sum_i int ||f(x_p(t)) - x_p'(t)||^2 dt by Gauss-Legendre, "
                    "degree * path_degree + 1 nodes per piece (exact)",
            "ridge": "none (the paper's loss)" if not self.ridge else
            f"+ {self.ridge} * total duration * ||C||_F^2 (C in scaled units)",
            "field_jacobian": "the polynomial's own derivative (jacobian()), for the "
                              "integrator's stiff fallback instead of finite differences",
        }
        if self.contracting:
            out.update({
                "constraint": "-sym(M J_f(x_p(t))) - tau M SOS on every path piece "
                              "(Dette-Studden form on u in [-1, 1])",
                "gram_basis": "kron(Chebyshev T_0..T_m in u, I_n)",
                "vertex_form": "SOS degree <= 1 (degree 2 on linear pieces, or degree 1): the "
                               "matrix is affine along a piece, so it is imposed PSD at the "
                               "pieces' end points, shared by neighbours (V = P(1)/2, "
                               "W = P(-1)/2; no Gram variables, no equalities)"
                               if self.tube_radius is None and str(self.solver).upper() != "SCS"
                               else "no (tube, or SCS)",
                "identity_imposed": "at deg + 1 Chebyshev points per piece",
                "rate_solved_for": f"(1 + {self.tau_margin}) tau; the certificate checks tau",
                "metric": "identity" if self.metric is None else self.metric,
                "solver": str(self.solver).upper(),
                "formulation": self._formulation_used(),
                "solver_options": {**sos.DEFAULT_OPTIONS.get(str(self.solver).upper(), {}),
                                   **(self.solver_options or {})},
                "objective_scaling": "loss / total duration (mean squared velocity error)",
                "coefficient_whitening": f"C = T Y, T from the SVD of the loss factor, "
                                         f"singular values floored at {WHITENING_FLOOR} s_max",
                "tube": "none: the paths only" if self.tube_radius is None else
                f"radius {self.tube_radius} (data units): SOS in (u, e), |delta| = r |e| <= r, "
                "multipliers 1 - u^2 and 1 - |e|^2, matrix Gram forms in tensor Chebyshev "
                "products of total degree <= ceil(D / 2) (and - 1); identity matched on tensor "
                "Chebyshev coefficients; checker: identity on "
                f"{tube.CHECK_POINTS_PER_PIECE} random tube points + grid per piece, and "
                f"lambda_max at {4 * tube.CHECK_POINTS_PER_PIECE} random tube points per piece",
                "lyapunov": "none" if self.lyapunov is None else
                f"V = x^T P x (P: {self.lyapunov}; scaled units x / L), dV/dt <= "
                f"-{self.lyapunov_rate} V (solved for (1 + {lyapunov.RATE_MARGIN}) times it) on {{V <= c}}, c = max V over the corners of the "
                f"training data's box inflated by {lyapunov.BOX_MARGIN}; SOS: -2 x^T P g - "
                "eps V = s0 + (c - V) s1, monomial Gram bases without constant, identity on "
                "monomial coefficients; checker: identity and decrease at "
                f"{lyapunov.CHECK_POINTS} random region points, Gram eigenvalues" +
                ("" if self.lyapunov != "demonstrations" else
                 "; P = argmin mean x^T P xdot / (|x||xdot|) over the training samples, "
                 "trace P = n, P >= 0.1 I (LPV-DS's P-QLF idea, convex form)"),
                "certificate_acceptance": f"certified rate >= (1 - {RATE_TOLERANCE}) tau; a "
                                          "solution the solver calls inaccurate (iteration "
                                          "limit) is kept only if it passes this check",
            })
        else:
            out["solver"] = "numpy.linalg.lstsq on the loss factor (minimum norm)"
        out["tube_sampling"] = (f"{TUBE_POINTS_PER_PATH} points per path, 16 directions "
                                f"(2-D) or 4n, radii geomspace(1e-3, 1, 31) * extent")
        return out


class VFP(PolynomialVectorField):
    """VF-P: least-squares polynomial vector field (no stability constraint).

    The baseline of El Khadir, Varley and Sindhwani (RSS 2019): the CVF-P
    estimator with the contraction constraint off, so the loss
    ``sum_i int ||f(x_p(t)) - x_p'(t)||^2 dt`` is minimised by least squares on
    the same loss factor (minimum-norm solution where the data leave the field
    undetermined, as on the paper's Figure 2 circle).

    Parameters
    ----------
    degree : int
        Degree d of the field's polynomials.
    path_degree : int
        Degree p of each demonstration's polynomial pieces in time.
    path_pieces : int or None
        Pieces per demonstration; None picks the fewest meeting ``path_tol``.
    path_tol : float
        Largest position error of the path fit, as a fraction of the data extent.
    goal_equilibrium : bool
        Leave out the constant monomial so that ``f(0) = 0`` (the goal).
    ridge : float
        Adds ``ridge * T_total * ||C||^2`` (scaled coefficients) to the loss; 0 is
        the paper's loss. A small value (1e-6) picks, among fields the data
        hardly distinguish, one with small coefficients (wider contraction tube).
    """

    name = "vfp"
    display_name = "VF-P"
    order = 4
    contracting = False
    param_constraints = dict(PATH_AND_FIELD_CONSTRAINTS)

    def __init__(self, degree: int = 5, path_degree: int = 1, path_pieces: int | None = None,
                 path_tol: float = 0.02, goal_equilibrium: bool = True, ridge: float = 0.0):
        self.degree = degree
        self.path_degree = path_degree
        self.path_pieces = path_pieces
        self.path_tol = path_tol
        self.goal_equilibrium = goal_equilibrium
        self.ridge = ridge


class CVFP(PolynomialVectorField):
    """CVF-P: contracting polynomial vector field (defaults: the paper's Table 1).

    The least-squares loss of VF-P subject to ``-sym(M J_f(x_p(t))) - tau M``
    positive semidefinite on every demonstration path, solved exactly by SOS.

    Parameters
    ----------
    degree : int
        Degree d of the field's polynomials.
    tau : float
        Contraction rate in 1/s: ``-sym(M J_f) >= tau M`` along the fitted paths.
    metric : None or nested list, shape (n_dims, n_dims)
        Constant symmetric positive definite metric M; None for the identity.
    solver : str
        A cvxpy SDP solver: "CLARABEL" (default), "SCS" (the paper's), "MOSEK", ...
    solver_options : dict or None
        Solver settings, e.g. ``{"max_iters": 2500}`` for SCS.
    formulation : {"auto", "direct", "cvxpy"}
        "direct": the conic data go straight to Clarabel/SCS; "cvxpy": the same
        data modelled and canonicalised by cvxpy (any solver, e.g. MOSEK);
        "auto": direct where possible.
    path_degree : int
        Degree p of each demonstration's polynomial pieces in time.
    path_pieces : int or None
        Pieces per demonstration; None picks the fewest meeting ``path_tol``.
    path_tol : float
        Largest position error of the path fit, as a fraction of the data extent.
    goal_equilibrium : bool
        Leave out the constant monomial so that ``f(0) = 0`` (the goal).
    ridge : float
        Adds ``ridge * T_total * ||C||^2`` (scaled coefficients) to the loss; 0 is
        the paper's loss. A small value (1e-6) picks, among fields the data
        hardly distinguish, one with small coefficients (wider contraction tube).
    tau_margin : float
        The program asks for rate ``(1 + tau_margin) tau`` while the certificate
        still checks ``tau``: room for a first-order solver's (SCS) residuals, so
        that an iteration-limited solution can still be certified. 0 (default)
        solves for tau itself.
    tube_radius : float or None
        None (default): the paper's constraint, on the paths only. A number r
        (data units, mm on LASA): ``-sym(M J_f(x_p(t) + delta)) - tau M`` SOS for
        every ``|delta| <= r`` too (:mod:`.tube`), so contraction is certified on
        a tube of radius r. 0 gives the curve program's fields in the tube form.
    lyapunov : {None, "identity", "demonstrations"}
        None (default): no condition off the data. Otherwise ``V(x) = x^T P x``
        (scaled units, goal at 0) must decrease, ``dV/dt <= -lyapunov_rate V``,
        on the region ``{V <= c}`` containing the training data's box
        (:mod:`.lyapunov`; SOS with an S-procedure multiplier): no spurious
        attractor there. ``P`` is the identity, or the one the demonstrations'
        velocities decrease most (a small SDP; recorded in the fit info).
    lyapunov_rate : float
        ``eps`` of the decrease condition, 1/s.
    """

    name = "cvfp"
    display_name = "CVF-P"
    order = 3
    contracting = True
    #: 3: Clarabel runs on one thread (``sos.DEFAULT_OPTIONS``), so a fit no longer depends
    #: on the machine's core count
    version = "3"
    param_constraints = {
        **PATH_AND_FIELD_CONSTRAINTS,
        "tau": Interval(float, 0, None, closed="neither"),
        "metric": [None, Check(_symmetric_positive_definite,
                               "a symmetric positive definite matrix (nested lists)")],
        # which solvers are installed, and in which formulation, is checked by validate_params
        "solver": String(),
        "solver_options": [None, Mapping()],
        "formulation": Options(sos.FORMULATIONS),
        "tau_margin": Interval(float, 0, 1, closed="left"),
        "tube_radius": [None, Interval(float, 0, None)],
        "lyapunov": [None, Options(("identity", "demonstrations"))],
        "lyapunov_rate": Interval(float, 0, None, closed="neither"),
    }
    # None is the paper's program, unchanged (tests/test_cvfp_tube.py): records made before
    # the tube existed keep their identity
    added_params = {"tube_radius": None, "lyapunov": None, "lyapunov_rate": 0.01}

    def __init__(self, degree: int = 5, tau: float = 1.0, metric: list | None = None,
                 solver: str = "CLARABEL", solver_options: dict | None = None,
                 formulation: str = "auto", path_degree: int = 1, path_pieces: int | None = None,
                 path_tol: float = 0.02, goal_equilibrium: bool = True, ridge: float = 0.0,
                 tau_margin: float = 0.0, tube_radius: float | None = None,
                 lyapunov: str | None = None, lyapunov_rate: float = 0.01):
        self.degree = degree
        self.tau = tau
        self.metric = metric
        self.solver = solver
        self.solver_options = solver_options
        self.formulation = formulation
        self.path_degree = path_degree
        self.path_pieces = path_pieces
        self.path_tol = path_tol
        self.goal_equilibrium = goal_equilibrium
        self.ridge = ridge
        self.tau_margin = tau_margin
        self.tube_radius = tube_radius
        self.lyapunov = lyapunov
        self.lyapunov_rate = lyapunov_rate
