"""A fixed quadratic Lyapunov function decreasing on a region: an SOS condition in ``x``.

The curve (and tube) conditions of CVF-P say nothing about the field away from
the demonstrations, where a polynomial may have spurious attractors. This
condition rules them out on a region ``Omega = {x : V(x) <= c}`` of the scaled
state space (``x / L``, goal at the origin), for a fixed
``V(x) = x^T P x`` (``P`` positive definite, chosen before the fit)::

    q(x) = -2 x^T P g(x) - eps x^T P x
         = z_0(x)^T Q_0 z_0(x) + (c - x^T P x) z_1(x)^T Q_1 z_1(x),   Q_0, Q_1 >= 0

with ``g`` the field in scaled units (``g(0) = 0``: the goal is an
equilibrium), ``z_0`` the monomials of degree ``1..m`` and ``z_1`` those of
degree ``1..m - 1`` (``m = ceil((d + 1) / 2)``; ``q`` has no constant or
linear term, so neither may the SOS side, and leaving the constant out of the
bases keeps the program strictly feasible). The identity is matched on
monomial coefficients (exact; the region is within ``|x| <= 1.5`` in scaled
units, where monomials of these degrees are well conditioned).

What it proves: on ``Omega``, ``dV/dt = 2 x^T P g(x) <= -eps V(x)``, so
``Omega`` is forward invariant and every trajectory starting in it converges to
the goal exponentially (``V(t) <= V(0) e^(-eps t)``): no other equilibrium, limit
cycle or attractor exists in ``Omega``. ``c`` is chosen so that ``Omega``
contains the box of the training data (inflated by :data:`BOX_MARGIN`), which
holds the protocol's grid starts.

The form is sufficient (Putinar with SOS multipliers of this degree), so the
program is globally optimal over the fields that have a certificate of this
degree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from itertools import product

import numpy as np

from . import sos
from .basis import monomial_exponents

#: the region contains the training data's bounding box inflated by this fraction (scaled
#: units), so that grid starts on floor/ceil-rounded coordinates are inside it
BOX_MARGIN = 0.05
#: random points of the region where the checker samples the identity and the decrease
CHECK_POINTS = 2000
#: the program asks for rate (1 + this) lyapunov_rate and the check accepts lyapunov_rate: room
#: for the solver's PSD residuals (Gram eigenvalues ~ -1e-5 at degree 7), which the certified
#: rate charges against the margin
RATE_MARGIN = 0.2
#: entries of the coefficient maps below this are rounding noise
ZERO = 1e-14


@dataclass(frozen=True)
class DecreaseForm:
    """How ``q(x)`` (degree ``<= degree + 1`` in ``n`` variables) is certified on ``Omega``.

    Attributes
    ----------
    field_degree : int
        Degree d of the field.
    n : int
        State dimension.
    gram_degrees : tuple of int
        ``(m,)`` or ``(m, m - 1)``: top degree of each block's basis (lowest 1).
    identity_exponents : ndarray, shape (n_identity, n)
        Monomials of degree ``2..2m`` on whose coefficients the identity is matched.
    """

    field_degree: int
    n: int
    gram_degrees: tuple[int, ...]
    identity_exponents: np.ndarray = field(repr=False, compare=False)

    def gram_exponents(self, block: int) -> np.ndarray:
        return monomial_exponents(self.n, self.gram_degrees[block], False)

    @property
    def block_sizes(self) -> tuple[int, ...]:
        return tuple(len(self.gram_exponents(b)) for b in range(len(self.gram_degrees)))

    def index(self) -> dict:
        return {tuple(e): i for i, e in enumerate(self.identity_exponents)}


@lru_cache(maxsize=None)
def decrease_form(field_degree: int, n: int) -> DecreaseForm:
    """The decrease form for a field of degree ``field_degree >= 1`` in ``n`` dimensions."""
    if field_degree < 1:
        raise ValueError(f"field_degree must be >= 1, got {field_degree}")
    m = (field_degree + 2) // 2  # ceil((d + 1) / 2)
    grams = (m,) if m == 1 else (m, m - 1)
    exps = monomial_exponents(n, 2 * m, False)
    exps = exps[exps.sum(axis=1) >= 2]
    exps.setflags(write=False)
    return DecreaseForm(field_degree, n, grams, exps)


def region_level(P: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """``c = max V`` over the corners of the box ``[lower, upper]`` inflated by BOX_MARGIN.

    Parameters
    ----------
    P : ndarray, shape (n, n)
    lower, upper : ndarray, shape (n,)
        The box in scaled units.
    """
    half = 0.5 * (upper - lower) * (1.0 + 2.0 * BOX_MARGIN)
    mid = 0.5 * (upper + lower)
    corners = np.array([mid + half * np.array(s) for s in product((-1.0, 1.0), repeat=len(mid))])
    return float(np.max(np.einsum("ka,ab,kb->k", corners, P, corners)))


def decrease_maps(field_exponents: np.ndarray, P: np.ndarray, rate: float,
                  form: DecreaseForm) -> tuple[np.ndarray, np.ndarray]:
    """``q``'s coefficients as ``maps @ vec(C) + offset`` (``C`` row-major, (n_terms, n)).

    Returns
    -------
    maps : ndarray, shape (n_identity, n_terms * n)
    offset : ndarray, shape (n_identity,)
    """
    n = form.n
    idx = form.index()
    maps = np.zeros((len(idx), len(field_exponents) * n))
    offset = np.zeros(len(idx))
    eye = np.eye(n, dtype=int)
    for k, e in enumerate(field_exponents):
        for a in range(n):
            row = idx[tuple(e + eye[a])]
            for b in range(n):
                maps[row, k * n + b] += -2.0 * P[a, b]
    for a in range(n):
        for b in range(n):
            offset[idx[tuple(eye[a] + eye[b])]] += -rate * P[a, b]
    return maps, offset


def gram_maps(form: DecreaseForm, P: np.ndarray, level: float,
              triangle: str = "upper") -> tuple[np.ndarray, ...]:
    """Maps from ``svec(Q_b)`` to the coefficients of block b's term, (n_identity, svec_b)."""
    n = form.n
    idx = form.index()
    eye = np.eye(n, dtype=int)
    # block 0's multiplier is 1; block 1's is c - x^T P x
    multipliers = [[(np.zeros(n, dtype=int), 1.0)],
                   [(np.zeros(n, dtype=int), level)] +
                   [(eye[a] + eye[b], -P[a, b]) for a in range(n) for b in range(n)]]
    out = []
    for block in range(len(form.gram_degrees)):
        E = form.gram_exponents(block)
        rows, cols = sos.svec_pairs(len(E), triangle)
        G = np.zeros((len(idx), len(rows)))
        for j, (r, s) in enumerate(zip(rows, cols)):
            # svec entry j is Q_rs (diagonal) or sqrt(2) Q_rs; the term is Q_rs z_r z_s (twice)
            weight = 1.0 if r == s else np.sqrt(2.0)
            for shift, w in multipliers[block]:
                G[idx[tuple(E[r] + E[s] + shift)], j] += weight * w
        G[np.abs(G) < ZERO] = 0.0
        out.append(G)
    return tuple(out)


def random_region_points(P: np.ndarray, level: float, count: int, seed: int = 0) -> np.ndarray:
    """Uniform points of ``{x^T P x <= level}`` plus its boundary on the axes of P, (N, n)."""
    n = P.shape[0]
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((count, n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    y = d * rng.uniform(size=(count, 1)) ** (1.0 / n)
    w, U = np.linalg.eigh(P)
    to_x = U / np.sqrt(w / level)  # x = U diag(sqrt(level / w)) y
    boundary = np.vstack([np.eye(n), -np.eye(n)])
    return np.vstack([y, boundary]) @ to_x.T


def decrease_values(g, P: np.ndarray, rate: float, X: np.ndarray) -> np.ndarray:
    """``q(x) = -2 x^T P g(x) - rate x^T P x`` at ``X`` (N, n), from the field ``g``."""
    return -2.0 * np.einsum("ka,ab,kb->k", X, P, g(X)) - rate * np.einsum("ka,ab,kb->k", X, P, X)


def sos_values(form: DecreaseForm, grams: list[np.ndarray], P: np.ndarray, level: float,
               X: np.ndarray) -> np.ndarray:
    """The SOS side at ``X`` (N, n), from the Gram matrices."""
    V = np.einsum("ka,ab,kb->k", X, P, X)
    mult = [np.ones(len(X)), level - V]
    out = np.zeros(len(X))
    for b, Q in enumerate(grams):
        z = np.prod(X[:, None, :] ** form.gram_exponents(b)[None], axis=2)  # (N, k_b)
        out += mult[b] * np.einsum("kp,pq,kq->k", z, 0.5 * (Q + Q.T), z)
    return out


def check_decrease_certificate(g, form: DecreaseForm, grams: list[np.ndarray], P: np.ndarray,
                               level: float, rate: float, *, n_check: int = CHECK_POINTS,
                               seed: int = 0, required_rate: float | None = None,
                               rate_tolerance: float = 1e-3) -> dict:
    """Check the decrease certificate on ``Omega`` without the solver.

    The certified rate: the bases have no constant term, so on ``Omega`` (where
    ``|x_i| <= rho = sqrt(c / lambda_min P)``) ``|z_b(x)|^2 <= W_b |x|^2`` with
    ``W_b = sum_k rho^(2 (deg z_bk - 1))``; with the multipliers in ``[0, c]`` the SOS
    side is ``>= -delta |x|^2``, ``delta = sum_b max(0, -lambda_min Q_b) W_b max mult_b``,
    hence ``dV/dt <= -(rate - delta / lambda_min P) V`` wherever the identity holds.

    Parameters
    ----------
    g : callable
        The field in scaled units, ``(N, n) -> (N, n)`` (from the model, not the solver).
    form, grams, P, level, rate
        The form, its Gram matrices ``(k_b, k_b)``, ``V``'s matrix, ``c`` and the ``eps``
        the program solved for (the identity's).
    required_rate : float, optional
        The rate to certify (default ``rate``).
    rate_tolerance : float
        Accept a certified rate ``>= (1 - rate_tolerance) required_rate``.

    Returns
    -------
    dict
        ``identity_residual_max`` (largest ``|q - SOS side|`` over the points),
        ``identity_residual_rel`` (over the largest ``|q|``), ``gram_min_eig``,
        ``certified_rate`` (above), ``decrease_min`` (the smallest sampled ``q(x) / V(x)``:
        ``>= 0`` where ``dV/dt <= -rate V`` holds), ``n_check_points``, ``verified``
        (identity residual relative <= 1e-6, certified rate accepted, and no sampled
        point violating the decrease by more than 1e-6 of its scale).
    """
    X = random_region_points(P, level, n_check, seed)
    q = decrease_values(g, P, rate, X)
    residual = np.abs(q - sos_values(form, grams, P, level, X))
    scale = float(np.abs(q).max()) or 1.0
    mins = [float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[0]) for Q in grams]
    p_min = float(np.linalg.eigvalsh(P)[0])
    rho2 = level / p_min
    delta = 0.0
    for b, lam in enumerate(mins):
        degrees = form.gram_exponents(b).sum(axis=1)
        weight = float(np.sum(rho2 ** (degrees - 1)))
        delta += max(0.0, -lam) * weight * (1.0 if b == 0 else level)
    certified = rate - delta / p_min
    V = np.einsum("ka,ab,kb->k", X, P, X)
    ratio = q / np.maximum(V, 1e-300)
    required = rate if required_rate is None else required_rate
    verified = bool(residual.max() <= 1e-6 * scale and
                    certified >= (1.0 - rate_tolerance) * required and q.min() >= -1e-6 * scale)
    return {"identity_residual_max": float(residual.max()),
            "identity_residual_rel": float(residual.max() / scale),
            "gram_min_eig": min(mins), "certified_rate": float(certified),
            "solved_rate": rate, "required_rate": required,
            "decrease_min": float(ratio.min()),
            "n_check_points": int(len(X)), "verified": verified}


def demonstration_metric(demos, scale: float, floor: float = 0.1) -> tuple[np.ndarray, dict]:
    """The ``P`` whose quadratic the demonstrations' velocities decrease most (an SDP).

    As LPV-DS's P-QLF estimation, in its simplest convex form: minimise the mean of
    ``x_i^T P xdot_i / (|x_i| |xdot_i|)`` over the training samples subject to
    ``trace P = n`` and ``P >= floor I`` (a bound on its condition number).

    Returns
    -------
    P : ndarray, shape (n, n)
    info : dict
        ``objective`` (the mean above at ``P``), ``objective_identity`` (at ``I``),
        ``fraction_decreasing`` (samples with ``x^T P xdot < 0``),
        ``fraction_decreasing_identity`` (the same for ``P = I``), ``floor``.
    """
    import cvxpy as cp

    X = np.vstack([d.x for d in demos]) / scale
    Xd = np.vstack([d.xdot for d in demos]) / scale
    norm = np.linalg.norm(X, axis=1) * np.linalg.norm(Xd, axis=1)
    keep = norm > 1e-12
    X, Xd, norm = X[keep], Xd[keep], norm[keep]
    n = X.shape[1]
    S = np.einsum("ka,kb->ab", X / norm[:, None], Xd) / len(X)  # mean of x xdot^T / norms
    Pv = cp.Variable((n, n), symmetric=True)
    problem = cp.Problem(cp.Minimize(cp.trace(Pv @ (0.5 * (S + S.T)))),
                         [cp.trace(Pv) == n, Pv >> floor * np.eye(n)])
    problem.solve(solver="CLARABEL")
    P = 0.5 * (Pv.value + Pv.value.T)
    w, U = np.linalg.eigh(P)
    P = (U * np.maximum(w, floor)) @ U.T

    def decreasing(M):
        return float(np.mean(np.einsum("ka,ab,kb->k", X, M, Xd) < 0))

    Ssym = 0.5 * (S + S.T)
    return P, {"objective": float(np.trace(P @ Ssym)),
               "objective_identity": float(np.trace(Ssym)),
               "fraction_decreasing": decreasing(P),
               "fraction_decreasing_identity": decreasing(np.eye(n)), "floor": floor}
