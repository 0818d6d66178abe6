"""The Gaussian mixture of LPV-DS and its mixing weights ``gamma_k(x)``.

The paper (Figueroa and Billard, CoRL 2018) clusters the positions with a
physically-consistent Bayesian non-parametric mixture: a distance-dependent
Chinese restaurant process whose prior links samples with similar velocity
directions, fitted by a collapsed Gibbs sampler (``phys-gmm``). The original
code (``ds-opt``'s ``demo_learn_lpvDS.m``, ``est_options.type``) offers two
alternatives to it, of which this module implements the first:

- type 1, "GMM-EM Model Selection via BIC" up to ``est_options.maxK = 15``
  components: here scikit-learn's :class:`~sklearn.mixture.GaussianMixture`
  (k-means initialisation, full covariances) for every K in ``1..max_components``
  and the K of lowest BIC;
- optionally (``direction_weight > 0``) the mixture is fitted on positions
  augmented with ``direction_weight * x'/|x'|`` (the paper's idea that one
  Gaussian should cover samples that move the same way), and only the position
  marginal is kept: ``gamma_k`` depends on ``x`` alone, as the LPV-DS needs.

After the fit the original code dilates covariances that are too thin
(``adjust_Covariances`` with ``tot_dilation_factor = 1``,
``rel_dilation_fact = 0.25`` in 2-D, 0.75 in 3-D): if the ratio of the
second-largest to the largest eigenvalue is below ``rel``, every eigenvalue
but the largest grows by ``lambda_max (rel - ratio)`` (the 2-D and 3-D rules
of the original, written for any dimension).

The mixing weights are the posterior responsibilities of the position mixture,
``gamma_k(x) = pi_k N(x; mu_k, Sigma_k) / sum_j pi_j N(x; mu_j, Sigma_j)``
(``posterior_probs_gmm(..., 'norm')``), from log-densities shifted by their row
maximum so that points far from every component get finite weights.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sklearn.mixture import GaussianMixture


def fit_bic_mixture(features: np.ndarray, max_components: int, seed: int,
                    reg_covar: float = 1e-6) -> tuple[GaussianMixture, dict]:
    """EM mixtures with 1..max_components components; the one of lowest BIC.

    Parameters
    ----------
    features : ndarray, shape (n_samples, n_features)
    max_components : int
        Largest K tried (fewer if the data have too few samples).
    seed : int
        ``random_state`` of every EM run (k-means initialisation).
    reg_covar : float
        Added to every covariance's diagonal by scikit-learn.

    Returns
    -------
    gmm : GaussianMixture
        The selected mixture.
    info : dict
        The BIC of every K tried and the chosen K.
    """
    # imported here, not at the top: the plugin lists it in `preload` (kept out of every
    # process start, imported when LPV-DS is resolved for a job)
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    n_samples, n_features = features.shape
    per_component = n_features + n_features * (n_features + 1) // 2 + 1
    k_max = max(1, min(int(max_components), n_samples // per_component))
    bics, best = {}, None
    for k in range(1, k_max + 1):
        gmm = GaussianMixture(n_components=k, covariance_type="full", init_params="kmeans",
                              n_init=1, max_iter=200, reg_covar=reg_covar, random_state=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            gmm.fit(features)
        bics[k] = float(gmm.bic(features))
        if best is None or bics[k] < bics[best[0]]:
            best = (k, gmm)
    k, gmm = best
    return gmm, {"bic_per_k": bics, "chosen_k": int(k), "max_k_tried": int(k_max),
                 "em_converged": bool(gmm.converged_), "em_n_iter": int(gmm.n_iter_)}


def dilate_covariances(covariances: np.ndarray, rel: float) -> np.ndarray:
    """Widen thin covariances as ``adjust_Covariances`` does (total factor 1).

    Parameters
    ----------
    covariances : ndarray, shape (n_components, n_dims, n_dims)
    rel : float
        Target ratio of the second-largest to the largest eigenvalue; 0 leaves
        the covariances as they are.

    Returns
    -------
    ndarray, shape (n_components, n_dims, n_dims)
    """
    out = np.array(covariances, float, copy=True)
    if rel <= 0 or out.shape[-1] < 2:
        return out
    for k, cov in enumerate(out):
        lam, vec = np.linalg.eigh(cov)  # ascending
        ratio = lam[-2] / lam[-1]
        if ratio < rel:
            lam[:-1] += lam[-1] * (rel - ratio)
            out[k] = (vec * lam) @ vec.T
    return out


class MixingWeights:
    """``gamma_k(x)``: posterior responsibilities of a Gaussian mixture over positions.

    Parameters
    ----------
    priors : ndarray, shape (n_components,)
    means : ndarray, shape (n_components, n_dims)
    covariances : ndarray, shape (n_components, n_dims, n_dims)
        Symmetric positive definite.
    """

    def __init__(self, priors, means, covariances):
        self.priors = np.asarray(priors, float)
        self.means = np.asarray(means, float)
        self.covariances = np.asarray(covariances, float)
        chol = np.linalg.cholesky(self.covariances)  # Sigma = L L^T
        n = self.means.shape[1]
        eye = np.broadcast_to(np.eye(n), chol.shape)
        # whitening W_k = L_k^-1: |W_k (x - mu_k)|^2 is the Mahalanobis distance
        self._whiten = np.linalg.solve(chol, eye)
        self._log_const = (np.log(self.priors) - np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(1)
                           - 0.5 * n * np.log(2.0 * np.pi))

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Weights at states ``X`` ``(n_points, n_dims)``: ``(n_points, n_components)``, rows sum to 1."""
        diff = X[:, None, :] - self.means[None]  # (N, K, n)
        white = np.einsum("kij,nkj->nki", self._whiten, diff)
        log_p = self._log_const - 0.5 * np.einsum("nki,nki->nk", white, white)
        resp = np.exp(log_p - log_p.max(axis=1, keepdims=True))
        return resp / resp.sum(axis=1, keepdims=True)
