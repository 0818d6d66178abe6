"""Checks of a fitted field's contraction that do not trust the solver.

- :func:`check_interval_certificate`: the SOS identity on dense points, the
  Gram eigenvalues, and from both a rigorous lower bound on
  ``lambda_min(P(u))`` over each path piece;
- :func:`contraction_certificate`: everything the fit reports about
  contraction (that SOS check, dense eigenvalue samples, the tube radius of
  the paper's Proposition 1 and an empirical one).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from lfdbench import Demonstration

from .contraction import (any_positive_eigenvalue, contraction_matrices,
                          max_largest_eigenvalue, whitened_contraction_matrices)
from .field import PolynomialField
from .paths import PiecewisePolynomialPath
from .sos import IntervalSOSForm

#: a CVF-P certificate is accepted if its certified rate is at least (1 - this) tau
RATE_TOLERANCE = 1e-3
#: empirical tube: points per demonstration path, directions, radii (fractions of the extent)
TUBE_POINTS_PER_PATH = 100
TUBE_RADII = np.geomspace(1e-3, 1.0, 31)


def check_interval_certificate(form: IntervalSOSForm, grams: list[list[np.ndarray]],
                               pmat_at, *, n_check: int | None = None) -> dict:
    """Check ``P_i(u) = sum_b w_b(u) Phi_b^T Q_ib Phi_b`` and ``Q_ib >= 0``, without the solver.

    Parameters
    ----------
    form : IntervalSOSForm
    grams : list (n_pieces) of lists of ndarray (k_b, k_b)
        Each piece's Gram matrices.
    pmat_at : callable
        ``pmat_at(u)`` returns ``P_i(u)`` for every piece, shape
        (n_pieces, len(u), n, n), computed from the model (not from the solver).
    n_check : int, optional
        Dense points per piece (default ``8 (D + 1)``, plus the end points).

    Returns
    -------
    dict
        ``identity_residual_max`` (largest spectral norm of ``P - SOS`` over the
        dense points, per piece the max), ``identity_residual_rel`` (over the
        largest ``|P|``), ``gram_min_eig`` (smallest eigenvalue of every Gram
        block), ``lambda_min_lower_bound`` (per piece: ``sum_b min(0,
        lambda_min Q_b) max w_b (m_b + 1) - residual``, a lower bound on
        ``lambda_min P(u)`` since ``|T_k| <= 1``; the residual is the dense
        sampled one), ``lambda_min_sampled`` (per piece, of ``P`` itself).
    """
    n_check = n_check or 8 * (form.degree + 1)
    u = np.concatenate([[-1.0, 1.0], np.cos(np.pi * (np.arange(n_check) + 0.5) / n_check)])
    P = np.asarray(pmat_at(u))
    n_pieces, n = P.shape[0], form.n
    if len(grams) != n_pieces:
        raise ValueError(f"{len(grams)} Gram sets for {n_pieces} pieces")
    sos_part = np.zeros_like(P)
    gram_min = np.empty((n_pieces, len(form.gram_degrees)))
    for b, (m, w) in enumerate(zip(form.gram_degrees, form.multipliers(u))):
        Q = np.stack([piece[b] for piece in grams])  # (pieces, k, k)
        Q = 0.5 * (Q + Q.transpose(0, 2, 1))
        basis = np.polynomial.chebyshev.chebvander(u, m)
        Qr = Q.reshape(n_pieces, m + 1, n, m + 1, n)
        sos_part += w[None, :, None, None] * np.einsum("up,xpaqb,uq->xuab", basis, Qr, basis,
                                                       optimize=True)
        gram_min[:, b] = np.linalg.eigvalsh(Q)[:, 0]
    weight = form.multiplier_max() * (np.array(form.gram_degrees) + 1)
    return identity_check_summary(P, sos_part, gram_min, weight)


def identity_check_summary(P: np.ndarray, sos_part: np.ndarray, gram_min: np.ndarray,
                           weight: np.ndarray) -> dict:
    """What an SOS identity check reports, from the two sides at the check points.

    Parameters
    ----------
    P, sos_part : ndarray, shape (n_pieces, n_points, n, n)
        The matrix polynomial from the model, and the SOS side from the Gram matrices.
    gram_min : ndarray, shape (n_pieces, n_blocks)
        The smallest eigenvalue of each Gram block.
    weight : ndarray, shape (n_blocks,)
        A bound on each block's basis term over the region (``|Phi_b y|^2 <= w_b |y|^2``).

    Returns
    -------
    dict
        See :func:`check_interval_certificate`.
    """
    n_pieces, n_points, n = P.shape[0], P.shape[1], P.shape[-1]
    R = (P - sos_part).reshape(-1, n, n)
    residual = np.abs(np.linalg.eigvalsh(0.5 * (R + R.transpose(0, 2, 1)))).max(axis=1)
    residual = residual.reshape(n_pieces, n_points).max(axis=1)
    lower = np.minimum(gram_min, 0.0) @ weight - residual
    sampled = np.linalg.eigvalsh(P.reshape(-1, n, n))[:, 0].reshape(n_pieces, n_points).min(axis=1)
    scale = float(np.abs(P).max()) or 1.0
    return {"identity_residual_max": float(residual.max()),
            "identity_residual_rel": float(residual.max() / scale),
            "gram_min_eig": float(gram_min.min()),
            "lambda_min_lower_bound": lower.tolist(),
            "lambda_min_sampled": sampled.tolist(),
            "n_check_points": int(n_points)}


def empirical_tube_radius(field: PolynomialField, centres: np.ndarray, metric: np.ndarray,
                          rate: float, extent: float, seed: int = 0) -> dict:
    """Largest sampled radius around ``centres`` with no violation of ``rate``-contraction.

    Points ``centre + r v`` for unit directions ``v`` (16 angles in 2-D; else
    the ``2n`` axis directions and ``2n`` random ones) are checked for
    ``lambda_max(sym(M J) + rate M) <= 0`` at radii ``TUBE_RADII * extent``,
    smallest first; the answer is the last radius before the first violation.
    """
    n = centres.shape[1]
    if n == 2:
        ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    else:
        rnd = np.random.default_rng(seed).standard_normal((2 * n, n))
        dirs = np.vstack([np.eye(n), -np.eye(n), rnd / np.linalg.norm(rnd, axis=1, keepdims=True)])
    radius, violated_at = 0.0, None
    # a field of degree <= 1 has one Jacobian everywhere: one centre gives every point's verdict
    checked = centres[:1] if field.degree <= 1 else centres
    for r in TUBE_RADII * extent:
        X = (checked[:, None, :] + r * dirs[None, :, :]).reshape(-1, n)
        if any_positive_eigenvalue(contraction_matrices(field.jacobian(X), metric, rate)):
            violated_at = float(r)
            break
        radius = float(r)
    return {"radius": radius, "first_violation_radius": violated_at,
            "capped": violated_at is None, "rate": float(rate), "n_centres": int(len(centres)),
            "n_directions": int(len(dirs)), "n_radii": int(len(TUBE_RADII))}


def proposition1_radius(field: PolynomialField, points: np.ndarray, metric: np.ndarray,
                        rate: float, extent: float, seed: int = 0) -> dict:
    """The tube of the paper's Proposition 1, ``epsilon = rate c / (2 n K)``.

    ``c = lambda_min(M)``; ``K`` bounds ``|grad sym(M J)_ij|`` on the box
    ``Omega`` = bounding box of ``points`` grown by a margin ``r``. The tube is
    only certified inside Omega, so the radius is ``max_r min(epsilon(r), r)``
    over the margins ``TUBE_RADII * extent``. ``K`` is the rigorous coefficient
    bound of :meth:`PolynomialField.sym_jacobian_gradient_bound` (on the
    origin-centred box containing Omega); ``epsilon_sampled_K`` uses ``K``
    estimated from 2000 random points of Omega instead (not a bound).
    """
    n = points.shape[1]
    c = float(np.linalg.eigvalsh(metric)[0])
    lo, hi = points.min(axis=0), points.max(axis=0)
    best = {"epsilon": 0.0, "margin": None, "K": None}
    gradient_coef = field.sym_jacobian_gradient_coef(metric)
    for r in TUBE_RADII * extent:
        radius = np.maximum(np.abs(lo - r), np.abs(hi + r))
        K = field.sym_jacobian_gradient_bound(radius, metric, gradient_coef)
        eps = rate * c / (2.0 * n * K) if K > 0 else np.inf
        if min(eps, r) > best["epsilon"]:
            best = {"epsilon": float(min(eps, r)), "margin": float(r), "K": float(K)}
    sampled = None
    if best["margin"] is not None:
        r = best["margin"]
        X = np.random.default_rng(seed).uniform(lo - r, hi + r, size=(2000, n))
        K_sampled = _sampled_K(field, X, metric)
        sampled = rate * c / (2.0 * n * K_sampled) if K_sampled > 0 else None
    # a constant Jacobian (K = 0) contracts everywhere: the radius is only capped by the margins
    return {"epsilon": best["epsilon"], "K_bound": best["K"], "box_margin": best["margin"],
            "capped": best["K"] == 0.0, "c": c, "rate": float(rate),
            "epsilon_sampled_K": sampled}


def _sampled_K(field: PolynomialField, X: np.ndarray, metric: np.ndarray, h: float = 1e-6) -> float:
    """``max_ij max_x ||grad sym(M J)_ij||`` by central differences at ``X``."""
    n = X.shape[1]
    step = h * field.scale
    grads = np.stack([(contraction_matrices(field.jacobian(X + step * e), metric, 0.0) -
                       contraction_matrices(field.jacobian(X - step * e), metric, 0.0)) / (2 * step)
                      for e in np.eye(n)], axis=-1)  # (N, n, n, n)
    return float(np.sqrt((grads ** 2).sum(axis=-1)).max())


def contraction_certificate(field: PolynomialField, paths: Sequence[PiecewisePolynomialPath],
                            demos: Sequence[Demonstration], metric: np.ndarray, tau: float, *,
                            required: bool, sos_check: dict | None = None,
                            sos_tau: float | None = None) -> dict:
    """Everything about contraction of ``field`` along ``paths`` (original units).

    Parameters
    ----------
    field : PolynomialField
    paths : sequence of PiecewisePolynomialPath
        The fitted paths, in data units.
    demos : sequence of Demonstration
        The raw samples.
    metric : ndarray, shape (n, n)
    tau : float
        Rate the eigenvalue samples refer to (0 for VF-P: plain contraction).
    required : bool
        Whether the method promises contraction (CVF-P); if not, ``verified``
        is None and ``applicable`` False.
    sos_check : dict, optional
        Result of :func:`check_interval_certificate`.
    sos_tau : float, optional
        The rate the SOS check's matrices subtract (the rate solved for, which
        a ``tau_margin`` puts above ``tau``); default ``tau``.
    """
    path_pts = np.vstack([p.dense() for p in paths])
    raw_pts = np.vstack([d.x for d in demos])
    extent = float(np.abs(raw_pts).max()) or 1.0
    J_path, J_raw = field.jacobian(path_pts), field.jacobian(raw_pts)
    min_rate_path = -max_largest_eigenvalue(whitened_contraction_matrices(J_path, metric))
    min_rate_raw = -max_largest_eigenvalue(whitened_contraction_matrices(J_raw, metric))

    def max_eig(J, rate):
        return max_largest_eigenvalue(contraction_matrices(J, metric, rate))

    out: dict[str, Any] = {
        "applicable": bool(required), "tau": float(tau),
        "metric_min_eig": float(np.linalg.eigvalsh(metric)[0]),
        "max_eig_path": max_eig(J_path, tau), "max_eig_samples": max_eig(J_raw, tau),
        "max_eig_samples_half_tau": max_eig(J_raw, tau / 2),
        "min_rate_path": min_rate_path, "min_rate_samples": min_rate_raw,
        "contracting_along_paths": bool(min_rate_path > 0),
        "contracting_along_samples": bool(min_rate_raw > 0),
        "n_path_points": int(len(path_pts)), "n_sample_points": int(len(raw_pts)),
    }
    rate = tau
    if sos_check is not None:
        lower = min(sos_check["lambda_min_lower_bound"])
        certified = (tau if sos_tau is None else sos_tau) + min(lower, 0.0) / out["metric_min_eig"]
        out["sos"] = sos_check
        out["certified_rate"] = float(certified)
        rate = certified
    centres = np.vstack([p.dense(max(2, TUBE_POINTS_PER_PATH // p.n_pieces)) for p in paths])
    if rate > 0:
        out["tube_proposition1"] = proposition1_radius(field, path_pts, metric, rate, extent)
        out["tube_empirical"] = empirical_tube_radius(field, centres, metric, rate / 2, extent)
    else:
        out["tube_proposition1"] = None
        out["tube_empirical"] = empirical_tube_radius(field, centres, metric, 0.0, extent)
    if required:
        out["verified"] = bool(sos_check is not None and
                               out["certified_rate"] >= (1.0 - RATE_TOLERANCE) * tau and
                               out["max_eig_path"] <= RATE_TOLERANCE * tau)
    else:
        out["verified"] = None
    return out
