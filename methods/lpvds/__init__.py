"""LPV-DS: the GMM-based linear parameter-varying dynamical system (Figueroa and Billard 2018).

- :mod:`.mixture`: the Gaussian mixture over positions (BIC-selected EM, the original
  code's documented alternative to its physically-consistent Gibbs sampler), the covariance
  dilation of the original code, and the mixing weights ``gamma_k(x)``;
- :mod:`.pqlf`: the P-QLF Lyapunov function ``V(x) = (x - x*)^T P (x - x*)`` estimated from
  the data, and the solver-independent check of the stability LMI;
- :mod:`.estimator`: the method plugin :class:`LPVDS` (the semidefinite program for the
  ``A_k``).
"""

from .estimator import LPVDS

__all__ = ["LPVDS"]
