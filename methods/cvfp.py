"""CVF-P: a polynomial vector field fitted under a contraction constraint, solved exactly by SOS.

El Khadir, Varley and Sindhwani, "Teleoperator Imitation with Continuous-time
Safety" (RSS 2019), Sections III-IV: the least-squares loss
``sum_i int ||f(x_p(t)) - x_p'(t)||^2 dt`` over polynomial fields of degree
``d``, subject to ``-sym(M J_f(x_p(t))) - tau M`` positive semidefinite on every
demonstration path, which on an interval is exactly a sum-of-squares condition
(Dette-Studden). The machinery is :mod:`lfdbench.polyfield` and
:mod:`lfdbench.sos`; VF-P (``methods/vfp.py``) is the same estimator with the
constraint off.
"""

from __future__ import annotations

from lfdbench.polyfield import PolynomialVectorField


class CVFP(PolynomialVectorField):
    """CVF-P: contracting polynomial vector field (defaults: the paper's Table 1).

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
    """

    name = "cvfp"
    version = "1"
    contracting = True

    def __init__(self, degree: int = 5, tau: float = 1.0, metric: list | None = None,
                 solver: str = "CLARABEL", solver_options: dict | None = None,
                 formulation: str = "auto", path_degree: int = 1, path_pieces: int | None = None,
                 path_tol: float = 0.02, goal_equilibrium: bool = True, ridge: float = 0.0,
                 tau_margin: float = 0.0):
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
