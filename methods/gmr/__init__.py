"""SEDS and CLF-DM: stable fields built on Gaussian mixture regression.

- :mod:`.mixture`: the Gaussian mixture regression both evaluate their field
  with (:class:`~.mixture.StackedGMR`), and small mixture helpers;
- :mod:`.kernels`: both fields and their Jacobians as compiled (numba) kernels,
  imported when a method runs (its ``preload``), never at plugin discovery;
- :mod:`.seds`: SEDS (Khansari-Zadeh and Billard 2011), a mixture of linear
  systems fitted under stability constraints;
- :mod:`.clfdm`: CLF-DM (Khansari-Zadeh and Billard 2014), a GMR field
  corrected online by a learned control Lyapunov function.
"""

from .clfdm import CLFDM
from .seds import SEDS

__all__ = ["CLFDM", "SEDS"]
