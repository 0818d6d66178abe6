"""Demonstrations as piecewise-polynomial paths in time.

Each demonstration is approximated by a least-squares spline, stored piece by
piece in Chebyshev form on ``u in [-1, 1]``; with ``n_pieces=None`` the breaks
adapt until every piece meets the position tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as cheb
from scipy.interpolate import make_lsq_spline

from lfdbench import Demonstration, InvalidDemonstrationError

#: most pieces per demonstration the adaptive path fit makes
MAX_PIECES = 64
#: dense points per piece for the eigenvalue samples along fitted paths
SAMPLES_PER_PIECE = 32


@dataclass(frozen=True)
class PiecewisePolynomialPath:
    """A path ``x_p(t)`` made of polynomial pieces in Chebyshev form.

    On piece ``k``, ``t in [breaks[k], breaks[k + 1]]`` maps to
    ``u = 2 (t - breaks[k]) / h_k - 1 in [-1, 1]`` and
    ``x_p = sum_j coef[k, j] T_j(u)``.

    Attributes
    ----------
    breaks : ndarray, shape (n_pieces + 1,)
    coef : ndarray, shape (n_pieces, degree + 1, n_dims)
    """

    breaks: np.ndarray
    coef: np.ndarray

    @property
    def n_pieces(self) -> int:
        return self.coef.shape[0]

    @property
    def degree(self) -> int:
        return self.coef.shape[1] - 1

    @property
    def n_dims(self) -> int:
        return self.coef.shape[2]

    @property
    def widths(self) -> np.ndarray:
        return np.diff(self.breaks)

    @classmethod
    def fit(cls, t: np.ndarray, x: np.ndarray, degree: int, breaks: np.ndarray | int
            ) -> "PiecewisePolynomialPath":
        """Least-squares spline of ``degree`` (continuity ``C^{degree - 1}``).

        Parameters
        ----------
        t : ndarray, shape (n_steps,)
        x : ndarray, shape (n_steps, n_dims)
        breaks : ndarray, shape (n_pieces + 1,), or int
            Piece boundaries from ``t[0]`` to ``t[-1]``, or a number of equal pieces.
        """
        t = np.asarray(t, float)
        if np.isscalar(breaks):
            breaks = np.linspace(t[0], t[-1], int(breaks) + 1)
        breaks = np.asarray(breaks, float)
        knots = np.r_[[t[0]] * (degree + 1), breaks[1:-1], [t[-1]] * (degree + 1)]
        spline = make_lsq_spline(t, np.asarray(x, float), knots, k=degree)
        nodes = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
        h = np.diff(breaks)
        tt = breaks[:-1, None] + 0.5 * h[:, None] * (nodes[None, :] + 1.0)  # (P, p + 1)
        values = spline(tt.ravel()).reshape(len(h), degree + 1, -1)
        inv = np.linalg.inv(cheb.chebvander(nodes, degree))  # values -> coefficients
        return cls(breaks, np.einsum("jq,pqn->pjn", inv, values))

    def piece_of(self, t: np.ndarray) -> np.ndarray:
        """Index of the piece holding each time, shape (N,)."""
        k = np.searchsorted(self.breaks, np.asarray(t, float), side="right") - 1
        return np.clip(k, 0, self.n_pieces - 1)

    def local(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (d/dt) at local points ``u`` of every piece.

        Returns
        -------
        x, xdot : ndarray, shape (n_pieces, len(u), n_dims)
        """
        u = np.asarray(u, float)
        V = cheb.chebvander(u, self.degree)  # (len(u), p + 1)
        x = np.einsum("uj,pjn->pun", V, self.coef)
        if self.degree == 0:
            return x, np.zeros_like(x)
        dcoef = cheb.chebder(self.coef, axis=1)  # (P, p, n), d/du
        dV = cheb.chebvander(u, self.degree - 1)
        xdot = np.einsum("uj,pjn->pun", dV, dcoef) * (2.0 / self.widths)[:, None, None]
        return x, xdot

    def evaluate(self, t: np.ndarray, derivative: bool = False) -> np.ndarray:
        """``x_p(t)`` (or ``x_p'(t)``) at times ``(N,)`` -> ``(N, n_dims)``."""
        t = np.asarray(t, float)
        k = self.piece_of(t)
        u = 2.0 * (t - self.breaks[k]) / self.widths[k] - 1.0
        if not derivative:
            return np.einsum("nj,njd->nd", cheb.chebvander(u, self.degree), self.coef[k])
        if self.degree == 0:
            return np.zeros((len(t), self.n_dims))
        dcoef = cheb.chebder(self.coef, axis=1)[k]
        return np.einsum("nj,njd->nd", cheb.chebvander(u, self.degree - 1), dcoef) * \
            (2.0 / self.widths[k])[:, None]

    def scaled(self, factor: float) -> "PiecewisePolynomialPath":
        """The path ``factor * x_p(t)`` (time unchanged)."""
        return PiecewisePolynomialPath(self.breaks, self.coef * factor)

    def dense(self, per_piece: int = SAMPLES_PER_PIECE) -> np.ndarray:
        """Points along the path, ``per_piece`` per piece incl. ends, shape (N, n_dims)."""
        x, _ = self.local(np.linspace(-1.0, 1.0, per_piece))
        return x.reshape(-1, self.n_dims)


def fit_demo_path(demo: Demonstration, degree: int, n_pieces: int | None, tol: float
                  ) -> tuple[PiecewisePolynomialPath, dict]:
    """Approximate one demonstration by a piecewise-polynomial path.

    With ``n_pieces=None`` the breaks adapt: starting from one piece, every
    piece whose largest position error exceeds ``tol`` (data units) is halved
    in time, until none does or another split would leave a piece with fewer
    than ``2 (degree + 1)`` samples or make more than :data:`MAX_PIECES`.

    Returns
    -------
    path : PiecewisePolynomialPath
    info : dict
        ``n_pieces``, ``max_error``, ``rms_error`` (positions), ``velocity_rms_error``
        (against the recorded velocities), ``tolerance_met``.
    """
    t, x = demo.t, demo.x
    if demo.n_steps < (n_pieces or 1) * (degree + 1):
        raise InvalidDemonstrationError(
            f"demonstration {demo.name!r} has {demo.n_steps} samples; a path of "
            f"{n_pieces or 1} piece(s) of degree {degree} needs at least "
            f"{(n_pieces or 1) * (degree + 1)}")
    breaks = np.linspace(t[0], t[-1], (n_pieces or 1) + 1)
    min_samples = 2 * (degree + 1)
    while True:
        path = PiecewisePolynomialPath.fit(t, x, degree, breaks)
        err = np.linalg.norm(path.evaluate(t) - x, axis=1)
        if n_pieces is not None:
            break
        piece = path.piece_of(t)
        piece_err = np.zeros(path.n_pieces)
        np.maximum.at(piece_err, piece, err)
        split = np.flatnonzero(piece_err > tol)
        split = split[np.bincount(piece, minlength=path.n_pieces)[split] >= 2 * min_samples]
        if split.size == 0 or path.n_pieces + split.size > MAX_PIECES:
            break
        breaks = np.sort(np.r_[breaks, 0.5 * (breaks[split] + breaks[split + 1])])
    v_err = np.linalg.norm(path.evaluate(t, derivative=True) - demo.xdot, axis=1)
    return path, {"name": demo.name, "n_pieces": int(path.n_pieces), "max_error": float(err.max()),
                  "rms_error": float(np.sqrt(np.mean(err ** 2))),
                  "velocity_rms_error": float(np.sqrt(np.mean(v_err ** 2))),
                  "tolerance_met": bool(err.max() <= tol)}
