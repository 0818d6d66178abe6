"""Sum-of-squares matrix constraints on an interval, the CVF-P conic program, and its solvers.

A symmetric matrix polynomial ``P(u)`` of degree at most ``D`` is positive
semidefinite on ``[-1, 1]`` if and only if (Dette and Studden 2002, Thm 2.5,
the form the seed paper states on ``[0, T]``)::

    D even:  P(u) = V(u) + (1 - u^2) W(u),      deg V <= D, deg W <= D - 2
    D odd:   P(u) = (1 + u) V(u) + (1 - u) W(u),  deg V, deg W <= D - 1

with ``V`` and ``W`` sum-of-squares matrices. A sum-of-squares matrix of degree
``2m`` is ``V(u) = (b(u) kron I_n)^T Q (b(u) kron I_n)`` with ``Q`` positive
semidefinite (its Gram matrix) and ``b(u)`` a basis of polynomials of degree at
most ``m``. Two choices keep this well conditioned (monomials in ``t`` of high
degree are not):

- ``b(u) = (T_0(u), ..., T_m(u))``, the Chebyshev polynomials on ``[-1, 1]``
  (each path piece is mapped to ``[-1, 1]``; positive constants such as the
  ``1/2`` in ``s = (1 + u)/2`` are absorbed in the Gram matrices);
- the polynomial identity is imposed at ``D + 1`` Chebyshev points
  (two polynomials of degree ``<= D`` that agree there are equal), not by
  matching monomial coefficients.

A degree bound ``D`` covers polynomials of lower degree too: ``s V`` and
``(1 - s) W`` of the odd form are SOS multiples of the even form and vice versa
(``s = s^2 + s(1 - s)``), so the form is chosen from ``D`` alone.

Where ``D <= 1`` the matrix is affine in ``u`` and PSD on ``[-1, 1]`` exactly
when it is at ``u = -1`` and ``u = 1``: :func:`build_vertex_program` then
imposes it at the path pieces' end points, shared by neighbouring pieces,
without Gram variables (the same feasible set, fewer and smaller cones).

The program (:func:`build_program`) is assembled directly in the conic
standard form the solvers take (``min 1/2 x'Px + q'x`` s.t. ``Ax + s = b``,
``s`` in zero x PSD cones); :func:`solve_program` hands it to Clarabel or SCS
through their own interfaces, or models the same data in cvxpy
(``formulation="cvxpy"``; any installed cvxpy SDP solver, e.g. MOSEK), whose
canonicalisation then costs more than Clarabel's solve (see
``benchmarks/bench_cvfp.py``). Status strings are cvxpy's in both cases.

:func:`.certificate.check_interval_certificate` re-checks a solution without
the solver: the residual of the SOS identity on dense points, the Gram
eigenvalues, and from both a rigorous lower bound on ``lambda_min(P(u))`` over
each piece.
"""

from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import scipy.sparse as sp

from lfdbench import ConfigError

#: cvxpy solvers that accept semidefinite constraints
SDP_SOLVERS = ("CLARABEL", "SCS", "MOSEK", "CVXOPT", "COPT", "SDPA")
#: solvers called through their own Python interface with our conic data
DIRECT_SOLVERS = ("CLARABEL", "SCS")
#: the triangle each solver's scaled PSD vectorisation (svec) uses, column-major
SVEC_TRIANGLE = {"CLARABEL": "upper", "SCS": "lower"}
FORMULATIONS = ("auto", "direct", "cvxpy")
#: settings used unless ``solver_options`` says otherwise. Clarabel's own 1e-8 gap tolerance
#: sits at the edge of double precision for these programs (it stalls at gap ~1.2e-8 on some
#: LASA shapes and reports AlmostSolved); SCS's own 1e-4 is too loose for the certificate
#: (certified rate 0.9988 tau on Angle). The certificate is checked independently anyway.
#: Clarabel's ``max_threads`` defaults to every core the process may use, and its threaded
#: operations on large PSD blocks sum in a thread-dependent order: a 7-D degree-3 fit moved
#: its coefficients by 8-19 % between 1, 2, 4 and 8 threads (an ill-conditioned program), so
#: one thread keeps a fit the same on every machine (and costs less CPU: 5.1 s instead of 7.8).
DEFAULT_OPTIONS = {"CLARABEL": {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7,
                                "max_threads": 1},
                   "SCS": {"eps_abs": 1e-6, "eps_rel": 1e-6}}


# -- svec: scaled vectorisation of symmetric matrices ------------------------------------------
@lru_cache(maxsize=None)
def svec_pairs(k: int, triangle: str = "upper") -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the svec entries of a ``k x k`` matrix, in order.

    ``"upper"``: ``(i, j), i <= j`` column by column (Clarabel); ``"lower"``:
    ``i >= j`` column by column (SCS). Off-diagonal entries carry ``sqrt(2)``.
    """
    if triangle == "upper":
        pairs = [(i, j) for j in range(k) for i in range(j + 1)]
    elif triangle == "lower":
        pairs = [(i, j) for j in range(k) for i in range(j, k)]
    else:
        raise ValueError(f"triangle must be 'upper' or 'lower', got {triangle!r}")
    rows, cols = (np.array(v, dtype=int) for v in zip(*pairs))
    rows.setflags(write=False)
    cols.setflags(write=False)
    return rows, cols


def svec_to_matrix(g: np.ndarray, k: int, triangle: str = "upper") -> np.ndarray:
    """Symmetric ``(k, k)`` matrix from its svec ``(k (k + 1) / 2,)``."""
    rows, cols = svec_pairs(k, triangle)
    vals = np.where(rows == cols, g, g / np.sqrt(2.0))
    Q = np.zeros((k, k))
    Q[rows, cols] = vals
    Q[cols, rows] = vals
    return Q


def matrix_to_svec(Q: np.ndarray, triangle: str = "upper") -> np.ndarray:
    """svec ``(k (k + 1) / 2,)`` of the symmetric part of ``Q`` ``(k, k)``."""
    Q = 0.5 * (Q + Q.T)
    rows, cols = svec_pairs(Q.shape[0], triangle)
    return np.where(rows == cols, Q[rows, cols], np.sqrt(2.0) * Q[rows, cols])


def vech_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(a, b), a <= b``: the entries of a symmetric ``n x n`` matrix that equalities fix."""
    return np.triu_indices(n)


# -- the Dette-Studden form on [-1, 1] ---------------------------------------------------------
@dataclass(frozen=True)
class IntervalSOSForm:
    """How a symmetric ``n x n`` matrix polynomial of degree ``<= degree`` is SOS on [-1, 1].

    Attributes
    ----------
    degree : int
        The degree bound ``D``.
    n : int
        Matrix size.
    kind : {"even", "odd"}
        Which Dette-Studden form ``D`` calls for.
    gram_degrees : tuple of int
        Degree ``m`` of the basis ``b(u)`` of each Gram block (one block for
        ``D = 0``, else two).
    nodes : ndarray, shape (D + 1,)
        Chebyshev points where the identity is imposed.
    """

    degree: int
    n: int
    kind: str
    gram_degrees: tuple[int, ...]
    nodes: np.ndarray = field(repr=False, compare=False)

    @property
    def block_sizes(self) -> tuple[int, ...]:
        """Side of each Gram matrix, ``(m + 1) n``."""
        return tuple((m + 1) * self.n for m in self.gram_degrees)

    def multipliers(self, u: np.ndarray) -> np.ndarray:
        """Nonnegative multipliers of the blocks on [-1, 1], shape (n_blocks, len(u))."""
        u = np.asarray(u, float)
        if self.kind == "odd":
            return np.stack([1.0 + u, 1.0 - u])
        if len(self.gram_degrees) == 1:
            return np.ones((1, len(u)))
        return np.stack([np.ones_like(u), 1.0 - u * u])

    def multiplier_max(self) -> np.ndarray:
        """``max_u`` of each multiplier on [-1, 1], shape (n_blocks,)."""
        return np.array([2.0, 2.0]) if self.kind == "odd" else np.ones(len(self.gram_degrees))

    def evaluate(self, grams: list[np.ndarray], u: np.ndarray) -> np.ndarray:
        """``sum_b w_b(u) Phi_b(u)^T Q_b Phi_b(u)`` at ``u``, shape (len(u), n, n)."""
        u = np.asarray(u, float)
        out = np.zeros((len(u), self.n, self.n))
        for Q, m, w in zip(grams, self.gram_degrees, self.multipliers(u)):
            basis = np.polynomial.chebyshev.chebvander(u, m)  # (len(u), m + 1)
            Qr = Q.reshape(m + 1, self.n, m + 1, self.n)
            out += w[:, None, None] * np.einsum("up,paqb,uq->uab", basis, Qr, basis)
        return out

    def gram_maps(self, triangle: str = "upper") -> tuple[np.ndarray, ...]:
        """Linear maps from ``svec(Q_b)`` to the vech of block b's term at the nodes.

        Returns
        -------
        tuple of ndarray, each of shape (len(nodes) * n (n + 1) / 2, k_b (k_b + 1) / 2)
            Rows ordered node by node, then by :func:`vech_pairs`.
        """
        return _gram_maps(self, triangle)


@lru_cache(maxsize=None)
def interval_sos_form(degree: int, n: int) -> IntervalSOSForm:
    """The Dette-Studden form for degree bound ``degree`` and matrix size ``n``."""
    if degree < 0:
        raise ValueError(f"degree must be >= 0, got {degree}")
    if degree % 2 == 0:
        kind, grams = "even", (degree // 2,) if degree == 0 else (degree // 2, degree // 2 - 1)
    else:
        kind, grams = "odd", ((degree - 1) // 2, (degree - 1) // 2)
    j = np.arange(degree + 1)
    nodes = np.cos((2 * j + 1) * np.pi / (2 * (degree + 1)))  # Chebyshev points, 1st kind
    nodes.setflags(write=False)
    return IntervalSOSForm(degree, n, kind, grams, nodes)


@lru_cache(maxsize=None)
def _gram_maps(form: IntervalSOSForm, triangle: str) -> tuple[np.ndarray, ...]:
    n, u = form.n, form.nodes
    a_idx, b_idx = vech_pairs(n)
    maps = []
    for m, w in zip(form.gram_degrees, form.multipliers(u)):
        k = (m + 1) * n
        basis = np.polynomial.chebyshev.chebvander(u, m)  # (n_nodes, m + 1)
        # full[node, a, b, (p, c), (q, e)] = w b_p b_q [a == c][b == e]
        eye = np.eye(n)
        full = np.einsum("u,up,uq,ac,be->uabpcqe", w, basis, basis, eye, eye)
        full = full.reshape(len(u), n, n, k, k)[:, a_idx, b_idx]  # (n_nodes, n_vech, k, k)
        rows, cols = svec_pairs(k, triangle)
        sym = full[..., rows, cols] + full[..., cols, rows]
        coef = np.where(rows == cols, 0.5 * sym, sym / np.sqrt(2.0))
        coef = coef.reshape(-1, len(rows))
        coef.setflags(write=False)
        maps.append(coef)
    return tuple(maps)


# -- the program -------------------------------------------------------------------------------
@dataclass
class ConicProgram:
    """``min 1/2 x'Px + q'x + const`` s.t. ``A x + s = b``, ``s`` in zero(n_eq) x PSD blocks.

    ``x = [coefficients (n_coef,), svec(Q_1), svec(Q_2), ...]``; the PSD rows
    are ``-svec(Q_j) + s = 0`` (:func:`build_program`), or, without Gram
    variables, ``s = svec`` of an affine matrix of the coefficients
    (:func:`build_vertex_program`). Either way the PSD blocks are
    ``s = b - A x`` on the rows after the first ``n_eq`` (:func:`unpack_grams`).
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    n_eq: int
    psd_sizes: list[int]
    n_coef: int
    triangle: str
    objective_constant: float = 0.0

    @property
    def n_variables(self) -> int:
        return self.A.shape[1]

    def gram_slices(self) -> list[slice]:
        """Each PSD block's slice of the PSD rows (``s[n_eq:]``, or ``x[n_coef:]`` when the
        blocks are Gram variables)."""
        out, start = [], 0
        for k in self.psd_sizes:
            size = k * (k + 1) // 2
            out.append(slice(start, start + size))
            start += size
        return out

    def size_info(self) -> dict:
        sizes, counts = np.unique(self.psd_sizes, return_counts=True)
        return {"n_variables": int(self.n_variables), "n_coefficients": int(self.n_coef),
                "n_equalities": int(self.n_eq), "n_psd_blocks": len(self.psd_sizes),
                "psd_block_sizes": {str(int(k)): int(c) for k, c in zip(sizes, counts)},
                "n_psd_rows": int(self.A.shape[0] - self.n_eq), "nnz_A": int(self.A.nnz)}


def build_program(loss_hessian: np.ndarray, loss_linear: np.ndarray, constraint_maps: np.ndarray,
                  constraint_offset: np.ndarray, form: IntervalSOSForm, *,
                  triangle: str = "upper", loss_constant: float = 0.0) -> ConicProgram:
    """Assemble the SOS program: a convex quadratic loss, one SOS constraint per piece.

    Parameters
    ----------
    loss_hessian : ndarray, shape (n_coef, n_coef)
        ``P`` of the objective ``1/2 x'Px + q'x`` in the coefficients.
    loss_linear : ndarray, shape (n_coef,)
        ``q``.
    constraint_maps : ndarray, shape (n_pieces, n_nodes * n_vech, n_coef)
        For each piece, the linear map from coefficients to the vech of the
        constrained matrix polynomial ``P(u)`` at the form's nodes.
    constraint_offset : ndarray, shape (n_pieces, n_nodes * n_vech)
        Its constant part, so that ``vech P(u_j) = maps @ x + offset``.
    form : IntervalSOSForm
    triangle : {"upper", "lower"}
        svec convention of the solver that will receive the data.
    """
    n_pieces, n_rows, n_coef = constraint_maps.shape
    gram = form.gram_maps(triangle)
    block_sizes = form.block_sizes
    # per piece: [maps, -G_1, -G_2] x = -offset  (Gram identity at the nodes)
    G = sp.hstack([sp.csr_matrix(g) for g in gram], format="csr")
    eq_gram = sp.kron(sp.identity(n_pieces, format="csr"), -G, format="csr")
    eq = sp.hstack([sp.csr_matrix(constraint_maps.reshape(n_pieces * n_rows, n_coef)), eq_gram],
                   format="csr")
    n_gram = eq_gram.shape[1]
    psd = sp.hstack([sp.csr_matrix((n_gram, n_coef)), -sp.identity(n_gram, format="csr")],
                    format="csr")
    A = sp.vstack([eq, psd], format="csc")
    b = np.concatenate([-constraint_offset.reshape(-1), np.zeros(n_gram)])
    n_x = n_coef + n_gram
    P = sp.block_diag([sp.csc_matrix(loss_hessian), sp.csc_matrix((n_gram, n_gram))], format="csc")
    q = np.concatenate([loss_linear, np.zeros(n_gram)])
    assert P.shape == (n_x, n_x) and A.shape[1] == n_x
    return ConicProgram(P=P, q=q, A=A, b=b, n_eq=n_pieces * n_rows,
                        psd_sizes=list(block_sizes) * n_pieces, n_coef=n_coef,
                        triangle=triangle, objective_constant=loss_constant)


def vech_to_svec(n: int, triangle: str = "upper") -> np.ndarray:
    """``S`` ``(n (n + 1) / 2, n (n + 1) / 2)`` with ``svec(X) = S vech(X)`` (:func:`vech_pairs`)."""
    a, b = vech_pairs(n)
    index = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(a, b))}
    rows, cols = svec_pairs(n, triangle)
    S = np.zeros((len(rows), len(a)))
    for r, (i, j) in enumerate(zip(rows, cols)):
        S[r, index[(min(i, j), max(i, j))]] = 1.0 if i == j else np.sqrt(2.0)
    return S


def build_vertex_program(loss_hessian: np.ndarray, loss_linear: np.ndarray,
                         vertex_maps: np.ndarray, vertex_offset: np.ndarray, n: int, *,
                         triangle: str = "upper", loss_constant: float = 0.0) -> ConicProgram:
    """The program whose constraints are ``P(x_v) >= 0`` at a few points: no Gram variables.

    Where the constrained matrix is affine along each piece (degree bound
    ``D <= 1``: a field of degree 2 on linear path pieces, or of degree 1), it is
    positive semidefinite on a piece if and only if it is at the piece's two
    end points, so the Dette-Studden Gram matrices are the end values
    (``V = P(1) / 2``, ``W = P(-1) / 2``) and adjacent pieces share them. Each
    PSD block is then ``s = svec(P(x_v))``, an affine function of the
    coefficients, with no equalities at all.

    Parameters
    ----------
    loss_hessian, loss_linear : ndarray, shapes (n_coef, n_coef), (n_coef,)
        As in :func:`build_program`.
    vertex_maps : ndarray, shape (n_vertices, n (n + 1) / 2, n_coef)
        Linear map from coefficients to ``vech P(x_v)`` (:func:`vech_pairs`).
    vertex_offset : ndarray, shape (n_vertices, n (n + 1) / 2)
        Its constant part.
    n : int
        Matrix size.
    """
    n_vertices, n_vech, n_coef = vertex_maps.shape
    S = vech_to_svec(n, triangle)
    A = sp.csc_matrix(-np.einsum("rs,vsc->vrc", S, vertex_maps).reshape(n_vertices * n_vech,
                                                                          n_coef))
    b = (vertex_offset @ S.T).reshape(-1)
    return ConicProgram(P=sp.csc_matrix(loss_hessian), q=np.asarray(loss_linear, float), A=A,
                        b=b, n_eq=0, psd_sizes=[n] * n_vertices, n_coef=n_coef,
                        triangle=triangle, objective_constant=loss_constant)


def append_constraint(program: ConicProgram, maps: np.ndarray, offset: np.ndarray,
                      gram: tuple[np.ndarray, ...], block_sizes: tuple[int, ...]) -> ConicProgram:
    """The program with one more SOS constraint ``maps @ x_coef + offset = sum_b G_b svec(Q_b)``.

    Parameters
    ----------
    program : ConicProgram
    maps : ndarray, shape (n_rows, n_coef)
        Linear map from the program's coefficients to the constrained polynomial's
        identity coefficients (or values).
    offset : ndarray, shape (n_rows,)
    gram : tuple of ndarray, each (n_rows, k_b (k_b + 1) / 2)
        Maps from each new Gram block's svec (in ``program.triangle``) to the same rows.
    block_sizes : tuple of int
        ``k_b``.

    Returns
    -------
    ConicProgram
        The new equalities follow the old ones; the new Gram blocks come last in ``x``
        and in ``psd_sizes``.
    """
    n_coef, n_eq = program.n_coef, program.n_eq
    n_gram_old = program.n_variables - n_coef
    G = sp.hstack([sp.csr_matrix(g) for g in gram], format="csr")
    n_new = G.shape[1]
    old_eq, old_psd = program.A[:n_eq], program.A[n_eq:]
    new_eq = sp.hstack([sp.csr_matrix(maps), sp.csr_matrix((len(maps), n_gram_old)), -G],
                       format="csr")
    old_eq = sp.hstack([old_eq, sp.csr_matrix((n_eq, n_new))], format="csr")
    old_psd = sp.hstack([old_psd, sp.csr_matrix((old_psd.shape[0], n_new))], format="csr")
    new_psd = sp.hstack([sp.csr_matrix((n_new, n_coef + n_gram_old)),
                         -sp.identity(n_new, format="csr")], format="csr")
    A = sp.vstack([old_eq, new_eq, old_psd, new_psd], format="csc")
    b = np.concatenate([program.b[:n_eq], -np.asarray(offset, float), program.b[n_eq:],
                        np.zeros(n_new)])
    P = sp.block_diag([program.P, sp.csc_matrix((n_new, n_new))], format="csc")
    q = np.concatenate([program.q, np.zeros(n_new)])
    return ConicProgram(P=P, q=q, A=A, b=b, n_eq=n_eq + len(maps),
                        psd_sizes=list(program.psd_sizes) + list(block_sizes), n_coef=n_coef,
                        triangle=program.triangle,
                        objective_constant=program.objective_constant)


# -- solving -----------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def installed_sdp_solvers() -> tuple[str, ...]:
    """The cvxpy SDP solvers installed here (probed once per process; imports cvxpy)."""
    import cvxpy as cp

    return tuple(s for s in SDP_SOLVERS if s in cp.installed_solvers())


def resolve_solver(solver: str, formulation: str = "auto") -> tuple[str, str]:
    """Validate a solver name and formulation; return ``(SOLVER, formulation)``.

    Clarabel and SCS in the direct formulation are found without importing
    cvxpy (half a second that would otherwise count as fit time).

    Raises
    ------
    ConfigError
        For a solver that is unknown, not installed, or not an SDP solver, and
        for a direct formulation with a solver that has none.
    """
    if formulation not in FORMULATIONS:
        raise ConfigError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    name = solver.upper() if isinstance(solver, str) else solver
    direct = name in DIRECT_SOLVERS and formulation in ("auto", "direct")
    if not (direct and importlib.util.find_spec(name.lower()) is not None) and \
            name not in installed_sdp_solvers():
        raise ConfigError(f"solver {solver!r} is not an installed cvxpy SDP solver; installed: "
                          f"{', '.join(installed_sdp_solvers()) or 'none'}")
    if formulation == "auto":
        formulation = "direct" if name in DIRECT_SOLVERS else "cvxpy"
    if formulation == "direct" and name not in DIRECT_SOLVERS:
        raise ConfigError(f"formulation 'direct' supports {DIRECT_SOLVERS}; use "
                          f"formulation='cvxpy' for {name}")
    return name, formulation


#: solver statuses in cvxpy's words, as cvxpy's own Clarabel and SCS interfaces map them
#: (kept here so that the direct formulation need not import cvxpy; a test compares them)
CLARABEL_STATUS = {"Solved": "optimal", "PrimalInfeasible": "infeasible",
                   "DualInfeasible": "unbounded", "AlmostSolved": "optimal_inaccurate",
                   "AlmostPrimalInfeasible": "infeasible_inaccurate",
                   "AlmostDualInfeasible": "unbounded_inaccurate", "MaxIterations": "user_limit",
                   "MaxTime": "user_limit", "NumericalError": "solver_error",
                   "InsufficientProgress": "solver_error", "Unsolved": "solver_error"}
SCS_STATUS = {1: "optimal", 2: "optimal_inaccurate", -1: "unbounded",
              -6: "unbounded_inaccurate", -2: "infeasible", -7: "infeasible_inaccurate",
              -4: "solver_error", -3: "solver_error", -5: "solver_error"}


@dataclass
class SolveResult:
    """What a solve returned: ``x`` (None unless a solution is present) and diagnostics."""

    x: np.ndarray | None
    status: str  # a cvxpy status string: "optimal", "infeasible", ...
    info: dict


def solve_program(program: ConicProgram, solver: str = "CLARABEL", options: dict | None = None,
                  formulation: str = "auto") -> SolveResult:
    """Solve a :class:`ConicProgram`.

    Parameters
    ----------
    program : ConicProgram
        Built with the svec triangle of ``solver`` (:data:`SVEC_TRIANGLE`; any
        triangle for ``formulation="cvxpy"``).
    solver : str
        A cvxpy solver name.
    options : dict, optional
        Solver settings (Clarabel ``DefaultSettings`` attributes, SCS keyword
        arguments such as ``max_iters``, or cvxpy ``solve`` keywords).
    formulation : {"auto", "direct", "cvxpy"}

    Returns
    -------
    SolveResult
        ``info`` holds ``solver``, ``formulation``, ``status``, ``solver_status``,
        ``iterations``, ``setup_s`` (canonicalisation or solver set-up),
        ``solve_s`` and ``objective``.
    """
    name, formulation = resolve_solver(solver, formulation)
    options = {**DEFAULT_OPTIONS.get(name, {}), **(options or {})}
    if formulation == "direct" and program.triangle != SVEC_TRIANGLE[name]:
        raise ValueError(f"{name} needs a program built with triangle={SVEC_TRIANGLE[name]!r}")
    run = {"CLARABEL": _solve_clarabel, "SCS": _solve_scs}.get(name) \
        if formulation == "direct" else _solve_cvxpy
    t0 = time.perf_counter()
    x, status, info = run(program, name, options)
    info.update(solver=name, formulation=formulation, status=status, options=options,
                wall_s=time.perf_counter() - t0)
    if x is not None and info.get("objective") is not None:
        info["objective"] = float(info["objective"]) + program.objective_constant
    return SolveResult(x if status in ("optimal", "optimal_inaccurate") else None, status, info)


def _solve_clarabel(program, name, options):
    import clarabel

    t0 = time.perf_counter()
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for key, value in options.items():
        if not hasattr(settings, key):
            raise ConfigError(f"solver_options: Clarabel has no setting {key!r}")
        setattr(settings, key, value)
    cones = [clarabel.ZeroConeT(program.n_eq)] + [clarabel.PSDTriangleConeT(k)
                                                  for k in program.psd_sizes]
    solver = clarabel.DefaultSolver(sp.triu(program.P, format="csc"), program.q, program.A,
                                    program.b, cones, settings)
    t1 = time.perf_counter()
    sol = solver.solve()
    t2 = time.perf_counter()
    status = CLARABEL_STATUS.get(str(sol.status), "solver_error")
    info = {"solver_status": str(sol.status), "iterations": int(sol.iterations),
            "setup_s": t1 - t0, "solve_s": t2 - t1, "solver_solve_time_s": float(sol.solve_time),
            "objective": float(sol.obj_val) if np.isfinite(sol.obj_val) else None,
            "solver_version": clarabel.__version__}
    return np.asarray(sol.x, float), status, info


def _solve_scs(program, name, options):
    import scs

    t0 = time.perf_counter()
    settings = {"verbose": False, **options}
    data = {"P": sp.triu(program.P, format="csc"), "A": program.A, "b": program.b,
            "c": program.q}
    cone = {"z": program.n_eq, "s": list(program.psd_sizes)}
    try:
        solver = scs.SCS(data, cone, **settings)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"solver_options for SCS: {exc}") from None
    t1 = time.perf_counter()
    sol = solver.solve()
    t2 = time.perf_counter()
    inf = sol["info"]
    status = SCS_STATUS.get(inf["status_val"], "solver_error")
    info = {"solver_status": str(inf["status"]), "iterations": int(inf["iter"]),
            "setup_s": t1 - t0, "solve_s": t2 - t1,
            "solver_solve_time_s": float(inf["solve_time"]) / 1e3,
            "objective": float(inf["pobj"]), "solver_version": scs.__version__}
    return np.asarray(sol["x"], float), status, info


def cvxpy_problem(program: ConicProgram, parametric: bool = False):
    """The program as a cvxpy ``Problem`` over one variable vector (compact matrix form).

    Parameters
    ----------
    program : ConicProgram
    parametric : bool
        Make the data-dependent parts (coefficient columns of the equalities,
        their right-hand side, the loss factor and linear term) cvxpy
        ``Parameter`` s, so that a problem of the same structure can be re-solved
        without canonicalising again (DPP).

    Returns
    -------
    problem : cvxpy.Problem
    x : cvxpy.Variable, shape (n_variables,)
    parameters : dict
        name -> Parameter (empty unless ``parametric``); see :func:`cvxpy_parameter_values`.
    """
    import cvxpy as cp

    x = cp.Variable(program.n_variables)
    n_eq, n_coef = program.n_eq, program.n_coef
    values = cvxpy_parameter_values(program)
    params = {}
    if parametric:
        params = {k: cp.Parameter(v.shape, name=k) for k, v in values.items()}
        for k, v in values.items():
            params[k].value = v
    data = params or values
    constraints = []
    if n_eq:
        gram_cols = program.A[:n_eq, n_coef:]
        constraints.append(data["A_coef"] @ x[:n_coef] + gram_cols @ x[n_coef:] == data["b_eq"])
    A_psd, b_psd = program.A[n_eq:], program.b[n_eq:]
    for k, sl in zip(program.psd_sizes, program.gram_slices()):
        rows, cols = svec_pairs(k, program.triangle)
        # the full (row-major) symmetric matrix from its svec slice
        off = rows != cols
        idx = np.arange(len(rows))
        value = np.where(off, 1.0 / np.sqrt(2.0), 1.0)
        S = sp.csr_matrix((np.r_[value, value[off]],
                           (np.r_[rows * k + cols, (cols * k + rows)[off]], np.r_[idx, idx[off]])),
                          shape=(k * k, len(rows)))
        A_k, m = A_psd[sl], sl.stop - sl.start
        cols = n_coef + sl.start + np.arange(m)
        if cols[-1] < A_k.shape[1] and not np.any(b_psd[sl]) and abs(
                A_k - sp.csr_matrix((-np.ones(m), (np.arange(m), cols)), shape=A_k.shape)
        ).sum() == 0:
            svec = x[cols[0]:cols[-1] + 1]  # a Gram variable, as build_program makes them
        else:
            svec = b_psd[sl] - A_k @ x
        constraints.append(cp.reshape(S @ svec, (k, k), order="C") >> 0)
    objective = cp.sum_squares(data["R"] @ x[:n_coef]) + data["q"] @ x[:n_coef]
    return cp.Problem(cp.Minimize(objective), constraints), x, params


def cvxpy_parameter_values(program: ConicProgram) -> dict[str, np.ndarray]:
    """The data of :func:`cvxpy_problem`: ``A_coef``, ``b_eq``, ``R`` (``R'R = P/2``), ``q``."""
    n_eq, n_coef = program.n_eq, program.n_coef
    w, V = np.linalg.eigh(0.5 * program.P[:n_coef, :n_coef].toarray())
    return {"A_coef": program.A[:n_eq, :n_coef].toarray(), "b_eq": program.b[:n_eq],
            "R": np.sqrt(np.maximum(w, 0.0))[:, None] * V.T, "q": program.q[:n_coef]}


def _solve_cvxpy(program, name, options):
    """Model the same conic data in cvxpy and let it canonicalise and solve.

    ``setup_s`` is everything ``Problem.solve`` spends outside the solver
    (canonicalisation, solver set-up, unpacking); ``solve_s`` the solver's own time.
    """
    import cvxpy as cp

    t0 = time.perf_counter()
    problem, x, _ = cvxpy_problem(program)
    t1 = time.perf_counter()
    try:
        problem.solve(solver=name, **options)
    except cp.error.SolverError as exc:
        return None, "solver_error", {"solver_status": str(exc), "iterations": None,
                                      "model_s": t1 - t0, "setup_s": None,
                                      "solve_s": time.perf_counter() - t1, "objective": None}
    except TypeError as exc:  # an unknown or mistyped solver setting
        raise ConfigError(f"solver_options for {name}: {exc}") from None
    wall = time.perf_counter() - t1
    stats = problem.solver_stats
    solver_s = stats.solve_time if stats.solve_time is not None else float("nan")
    info = {"solver_status": problem.status, "iterations": stats.num_iters,
            "model_s": t1 - t0, "setup_s": wall - solver_s, "solve_s": solver_s,
            "cvxpy_compilation_s": problem.compilation_time,
            "objective": float(problem.value)
            if problem.value is not None and np.isfinite(problem.value) else None,
            "cvxpy_version": cp.__version__}
    value = None if x.value is None else np.asarray(x.value, float)
    return value, problem.status, info


def psd_values(program: ConicProgram, x: np.ndarray) -> np.ndarray:
    """``s = b - A x`` on the PSD rows: the svec of every PSD block at ``x``, concatenated.

    For the Gram-variable form (PSD rows ``-svec(Q) + s = 0``) this is exactly
    ``x[n_coef:]``.
    """
    n_eq = program.n_eq
    return program.b[n_eq:] - program.A[n_eq:] @ np.asarray(x, float)


def unpack_grams(program: ConicProgram, x: np.ndarray) -> list[np.ndarray]:
    """The PSD blocks ``(k, k)`` of a solution ``x`` (Gram matrices), block by block."""
    s = psd_values(program, x)
    return [svec_to_matrix(s[sl], k, program.triangle)
            for k, sl in zip(program.psd_sizes, program.gram_slices())]
