"""Neural methods in JAX (optional extra ``lfdbench[neural]``: jax, jaxlib, optax).

Three plugins, one module each, on a shared core (:mod:`.common`: data,
PyTorch-style dense layers, a full-batch Adam loop compiled as one
``lax.scan``, a jit-compiled batched field):

- :mod:`.nnbc`: ``nnbc``, an MLP regressing velocity on position, no stability
  term (behaviour cloning; the neural counterpart of VF-P);
- :mod:`.sdsef`: ``sdsef``, Euclideanizing Flows (Rana et al., L4DC 2020): a
  learned diffeomorphism of coupling layers with random Fourier features,
  the field a gradient descent towards the goal's image pulled back through
  the Jacobian; globally stable by construction;
- :mod:`.sdd`: ``sdd``, stable deep dynamics (Manek and Kolter, NeurIPS
  2019): a nominal MLP field projected onto the half-space that decreases a
  learned input-convex Lyapunov function; globally stable by construction.

Without the extra ``lfdbench list`` shows these methods as unavailable with the
install command: JAX is their ``preload``, looked up at discovery and imported only
when one of them runs (:mod:`.common`).
"""

from .nnbc import NNBC
from .sdd import SDD
from .sdsef import SDSEF

__all__ = ["NNBC", "SDD", "SDSEF"]
