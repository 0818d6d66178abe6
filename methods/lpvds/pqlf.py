"""The P-QLF of LPV-DS: ``V(x) = (x - x*)^T P (x - x*)``, learned from data, and its LMI check.

LPV-DS's field ``f(x) = sum_k gamma_k(x) (A_k x + b_k)`` with ``b_k = -A_k x*``
is globally asymptotically stable at ``x*`` when, for one symmetric ``P > 0``,
every ``A_k^T P + P A_k`` is negative definite (the paper's Proposition for
the P-QLF): then ``dV/dt = sum_k gamma_k (x-x*)^T (A_k^T P + P A_k) (x-x*) < 0``
away from ``x*``, because the ``gamma_k`` are non-negative and sum to one.

P is estimated first, as the original code does (``ds-opt``'s
``learn_wsaqf(Data_sh)`` with no asymmetric components, which calls CLF-DM's
``learnEnergy``; Khansari-Zadeh and Billard 2014): with the data shifted to
the attractor and ``psi_i = grad V(x_i) . x'_i / (|grad V(x_i)| |x'_i|)``
(the cosine between the energy's gradient and the demonstrated velocity), it
minimises ``sum_i psi_i^2 [psi_i > 0] - w psi_i^2 [psi_i < 0]`` with
``w = 1e-4`` (points where the demonstration climbs V are penalised, points
where it descends are rewarded slightly), subject to ``P`` symmetric, every
eigenvalue ``>= tol_mat_bias = 0.1`` and ``trace P = d^2``
(``upperBoundEigenValue``), from ``P = I``. The original solves it with
MATLAB's fmincon (interior point, tolerances 1e-10, 1000 iterations, finite
differences); here SciPy's SLSQP with finite differences and the same limits.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

#: the original's ``Vxf0.w``: weight of the reward for descending V
DESCENT_WEIGHT = 1e-4
#: the original's ``options.tol_mat_bias``: lower bound on P's eigenvalues
MIN_EIGENVALUE = 0.1


def _symmetric(params: np.ndarray, d: int) -> np.ndarray:
    P = np.zeros((d, d))
    rows, cols = np.triu_indices(d)
    P[rows, cols] = params
    P[cols, rows] = params
    return P


def energy_objective(P: np.ndarray, X: np.ndarray, Xdot: np.ndarray,
                     w: float = DESCENT_WEIGHT) -> float:
    """CLF-DM's energy objective for a quadratic ``V = x^T P x`` (data at the attractor).

    Parameters
    ----------
    P : ndarray, shape (n_dims, n_dims)
    X, Xdot : ndarray, shape (n_samples, n_dims)
        Positions relative to the attractor and their velocities.
    w : float
        Weight of the (negative) term for samples along which V decreases.

    Returns
    -------
    float
    """
    grad = X @ (P + P.T)  # grad V = (P + P^T) x
    vdot = np.sum(grad * Xdot, axis=1)
    norms = np.linalg.norm(grad, axis=1) * np.linalg.norm(Xdot, axis=1)
    psi = np.divide(vdot, norms, out=np.zeros_like(vdot), where=norms > 0)
    return float(np.sum(np.where(psi > 0, psi ** 2, -w * psi ** 2)))


def learn_p(X: np.ndarray, Xdot: np.ndarray, max_iter: int = 1000,
            tol: float = 1e-10) -> tuple[np.ndarray, dict]:
    """Estimate the P-QLF matrix from the data, as ``learn_wsaqf`` (L = 0).

    Parameters
    ----------
    X, Xdot : ndarray, shape (n_samples, n_dims)
        Positions relative to the attractor and their velocities.
    max_iter : int
    tol : float
        SLSQP's ``ftol``.

    Returns
    -------
    P : ndarray, shape (n_dims, n_dims)
        Symmetric, eigenvalues >= 0.1 (up to SLSQP's constraint tolerance), trace d^2.
    info : dict
        Optimiser diagnostics and the objective before and after.
    """
    d = X.shape[1]
    rows, cols = np.triu_indices(d)
    p0 = np.eye(d)[rows, cols]

    def fun(p):
        return energy_objective(_symmetric(p, d), X, Xdot)

    constraints = [
        {"type": "ineq", "fun": lambda p: np.linalg.eigvalsh(_symmetric(p, d)) - MIN_EIGENVALUE},
        {"type": "eq", "fun": lambda p: np.array([np.trace(_symmetric(p, d)) - d ** 2])},
    ]
    res = minimize(fun, p0, method="SLSQP", constraints=constraints,
                   options={"maxiter": int(max_iter), "ftol": float(tol)})
    P = _symmetric(res.x, d)
    info = {"library": "scipy.optimize.minimize", "method": "SLSQP (finite differences)",
            "success": bool(res.success), "status": int(res.status), "message": str(res.message),
            "n_iter": int(getattr(res, "nit", -1)), "objective_initial": fun(p0),
            "objective_final": fun(res.x), "eigenvalues": np.linalg.eigvalsh(P).tolist(),
            "trace": float(np.trace(P))}
    return P, info


def lmi_check(A: np.ndarray, P: np.ndarray, eps: float, rel_tol: float = 1e-6) -> dict:
    """Check the P-QLF stability conditions on fitted parameters, independently of any solver.

    ``verified`` needs ``P`` symmetric positive definite and the largest
    eigenvalue of every ``A_k^T P + P A_k`` strictly negative (which is what
    makes V a strict Lyapunov function); ``margin_met`` also asks for the
    program's margin, ``<= -eps``, up to ``rel_tol`` of the matrices' scale
    (the solver's residuals).

    Parameters
    ----------
    A : ndarray, shape (n_components, n_dims, n_dims)
    P : ndarray, shape (n_dims, n_dims)
    eps : float
        The margin the program imposed.
    rel_tol : float
        Tolerance for the margin, relative to ``max(1, max_k |A_k^T P + P A_k|_2)``.

    Returns
    -------
    dict
        ``verified``, ``margin_met``, ``max_eig_lmi`` and per component, ``min_eig_P``,
        ``p_asymmetry``.
    """
    A = np.asarray(A, float)
    P = np.asarray(P, float)
    asym = float(np.max(np.abs(P - P.T)))
    P_sym = 0.5 * (P + P.T)
    min_eig_p = float(np.linalg.eigvalsh(P_sym).min())
    lmi = A.transpose(0, 2, 1) @ P_sym + P_sym @ A
    lmi = 0.5 * (lmi + lmi.transpose(0, 2, 1))
    eigs = np.linalg.eigvalsh(lmi)  # (K, d), ascending
    max_eig = eigs[:, -1]
    scale = max(1.0, float(np.abs(eigs).max()))
    verified = bool(min_eig_p > 0 and asym <= rel_tol * max(1.0, np.abs(P).max())
                    and np.all(max_eig < 0))
    return {"verified": verified,
            "margin_met": bool(verified and np.all(max_eig <= -eps + rel_tol * scale)),
            "max_eig_lmi": float(max_eig.max()),
            "max_eig_lmi_per_component": max_eig.tolist(),
            "required_max_eig_lmi": -float(eps),
            "min_eig_P": min_eig_p, "p_asymmetry": asym,
            "condition": "P = P^T > 0 and eig_max(A_k^T P + P A_k) < 0 for every k "
                         "(numpy eigvalsh on the stored parameters)"}
