"""NN/BC: behaviour cloning of a velocity field by an MLP, with no stability term.

The neural counterpart of VF-P: ``x' = s_v * g(x / s_x)`` with g an MLP fitted by
least squares to the demonstrated velocities at the demonstrated positions.
Nothing keeps a rollout on the data or makes the goal an attractor, which is
what the stable methods are compared against.

There is no single paper: the peer benchmark stable-imitation-policy (Abyaneh
et al.; its ``NN`` network, "equivalent to behavioral cloning") uses an MLP
2-512-256-128-64-2 with LeakyReLU(0.1), Adam at 1e-3 decayed linearly to 1e-5,
MSE, gradient norm clipped at 0.5, on normalised data. This plugin keeps the
activation, optimiser, schedule, loss and clipping, and by default uses a
smaller MLP trained full-batch for a fixed number of iterations so that a LASA
fit takes seconds on two CPU cores (the sizes and iterations are parameters;
``hidden=[512, 256, 128, 64]`` restores the peer's network).
"""

from __future__ import annotations

import numpy as np

from lfdbench import Interval, Options, Sequence

from .common import (ACTIVATIONS, DTYPE, NeuralFieldMethod, adam, init_mlp, jax, jnp, mlp, optax,
                     train_full_batch)

CITATION = """@article{abyaneh2024globally,
  author  = {Abyaneh, Amin and Guzm{\\'a}n, Mariana Sosa and Lin, Hsiu-Chin},
  title   = {Globally Stable Neural Imitation Policies},
  journal = {arXiv preprint arXiv:2403.04118},
  year    = {2024}
}"""


class NNBC(NeuralFieldMethod):
    """Neural field / behaviour cloning: an MLP regressing velocity on position (no stability)."""

    name = "nnbc"
    display_name = "NN/BC"
    order = 7
    #: 2: XLA's thread pool has one thread on every machine (common._start_backend_on_one_cpu)
    version = "2"
    reference = ("behaviour cloning of x' = f(x) by an MLP, as the NN baseline of A. Abyaneh et "
                 "al., 'Globally Stable Neural Imitation Policies', arXiv:2403.04118, 2024")
    citations = (CITATION,)

    param_constraints = {
        "hidden": Sequence(Interval(int, 1, None), min_length=1),
        "activation": Options(sorted(ACTIVATIONS)),
        "n_iter": Interval(int, 1, None),
        "learning_rate": Interval(float, 0, None, closed="neither"),
        "lr_end_factor": Interval(float, 0, 1, closed="right"),
        "clip_norm": Interval(float, 0, None, closed="neither"),
        "subsample": Interval(int, 1, None),
        "seed": [None, Interval(int, 0, None)],
    }

    def __init__(self, hidden=(128, 128), activation: str = "leaky_relu_0.1", n_iter: int = 2000,
                 learning_rate: float = 1e-3, lr_end_factor: float = 0.01, clip_norm: float = 0.5,
                 subsample: int = 4, seed: int | None = None):
        self.hidden = hidden
        self.activation = activation
        self.n_iter = n_iter
        self.learning_rate = learning_rate
        self.lr_end_factor = lr_end_factor
        self.clip_norm = clip_norm
        self.subsample = subsample
        self.seed = seed

    def _train(self, X, V, key):
        scale_x = float(np.max(np.linalg.norm(X, axis=1)))
        scale_v = float(np.sqrt(np.mean(np.sum(V ** 2, axis=1))))
        if not (scale_x > 0 and scale_v > 0):
            raise ValueError("NN/BC needs demonstrations that move away from the origin")
        sizes = [X.shape[1], *map(int, self.hidden), X.shape[1]]
        # one compiled initialisation (eager random ops would each compile on their own)
        params = {"mlp": jax.jit(lambda k: init_mlp(k, sizes))(key),
                  "scale_x": jnp.asarray(scale_x, DTYPE), "scale_v": jnp.asarray(scale_v, DTYPE)}
        act = ACTIVATIONS[self.activation]
        Xs, Vs = jnp.asarray(X / scale_x, DTYPE), jnp.asarray(V / scale_v, DTYPE)

        def loss(net, Xs, Vs):
            return jnp.mean(jnp.sum((mlp(net, Xs, act) - Vs) ** 2, axis=1))

        schedule = optax.linear_schedule(self.learning_rate, self.learning_rate * self.lr_end_factor,
                                         int(self.n_iter))
        net, training = train_full_batch(loss, params["mlp"], (Xs, Vs), n_iter=self.n_iter,
                                         optimizer=adam(schedule, clip_norm=self.clip_norm))
        params["mlp"] = net
        return params, {"scale_x": scale_x, "scale_v": scale_v, "training": training,
                        "loss_units": "mean ||f - x'||^2 in units of scale_v^2"}

    def _field_function(self):
        act = ACTIVATIONS[self.activation]

        def field(p, X):
            return mlp(p["mlp"], X / p["scale_x"], act) * p["scale_v"]

        return field

    def choices(self) -> dict:
        return {
            "network": f"MLP {list(map(int, self.hidden))} hidden, {self.activation} "
                       "(the peer's NN: 512-256-128-64, LeakyReLU 0.1), PyTorch nn.Linear init",
            "scaling": "positions / max |x| of the training samples, velocities / their RMS "
                       "norm (isotropic)",
            "data": f"every {self.subsample}-th sample of each training demonstration and its "
                    "last; velocities as given by the task",
            "loss": "mean squared velocity error (no stability term)",
            "optimizer": f"Adam, full batch, {self.n_iter} iterations, learning rate "
                         f"{self.learning_rate} decayed linearly to x{self.lr_end_factor} (the "
                         f"peer's LinearLR), gradient global norm clipped at {self.clip_norm}; "
                         "the iterate of lowest training loss is kept (as the peer)",
            "precision": "float32",
        }
