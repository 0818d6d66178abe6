"""SDS-EF: Euclideanizing Flows (Rana, Li, Fox, Boots, Ramos and Ratliff, L4DC 2020).

A learned diffeomorphism ``y = phi(x)`` (a chain of affine coupling layers)
maps the state space to a latent space in which the motion is a gradient
descent on a potential centred at the goal's image, ``y* = phi(x*)``::

    y' = -s(x) grad Psi(y - y*),        x' = J_phi(x)^-1 y',

with ``s(x) = exp(h(x)) + eps > 0`` a learned speed. ``|y - y*|`` decreases
along every solution at the rate ``s(x) |grad Psi|``, so every start
converges to ``y*`` and, ``phi`` being a diffeomorphism of the plane (each
layer is invertible with a triangular Jacobian of positive diagonal), every
state converges to the goal: globally stable by construction, whatever the
parameters. Training only fits ``x'`` to the demonstrated velocities.

Architecture and training as the authors' code (``mrana6/euclideanizing_flows``,
``main.py`` with ``coupling_network_type='rffn'``):

- positions scaled per axis to [-0.5, 0.5] over the training data (the code's
  ``LASA`` loader), velocities by the same factors;
- 10 coupling layers with alternating masks; in each, the scale ``log s`` and
  translation ``t`` of the unmasked coordinate are random-Fourier-feature
  networks of the masked one: 200 features ``cos(W x + b)``, ``W ~ N(0, 1/sigma^2)``
  with ``sigma = 0.45``, ``b ~ U(0, 2 pi)``, both fixed, and a learned linear
  read-out without bias initialised at zero (so the flow starts as the identity);
- latent potential gradient ``(y - y*) / |y - y*|`` (``F.normalize``: unit
  latent speed, the code's choice; ``latent_potential="quadratic"`` gives the
  paper's other option, ``y - y*``);
- learned speed ``s(x) = exp(h(x)) + 1e-12``, h an MLP 2-100-100-1 with
  LeakyReLU;
- Smooth-L1 loss (``nn.SmoothL1Loss``, beta 1) on the scaled velocities, Adam,
  learning rate 1e-4, weight decay 1e-10, gradient norm clipped at 0.1,
  full batch, the best iterate kept.

Where this plugin differs, for the budget of ~10 s per LASA job on two cores
(every choice is recorded in the run record; each is a parameter, and
``n_features=200, subsample=4, n_iter=5000, learning_rate=1e-4,
latent_potential="norm"`` is the code's setting):

- 50 random features per network, not 200 (one Adam step on 1,000 samples
  with 200 features took ~0.5 s here; with 50 features on 250 samples ~16 ms);
- every 16th sample of the task's demonstrations (250 for four LASA
  demonstrations), the task's velocities as given (the code takes every 4th
  sample after a Savitzky-Golay smoothing and a trimming of slow ends, and
  re-differentiates);
- a fixed 500 full-batch iterations at learning rate 1e-3 (the code: 5,000
  epochs at 1e-4, stopping after 250 without improvement); its loss clip at
  1e3 is not used;
- the latent potential ``sqrt(|y - y*|^2 + delta^2)`` with ``delta = 0.02``
  (scaled units) by default: the code's ``F.normalize`` gives a field of
  constant latent speed that is discontinuous at the goal, where the harness's
  RK45 chatters and stalls (measured on Angle: 3 of the 30 rollouts, the
  reproductions that reach the goal before T_i, ended ``solver_failed``). The
  smoothed norm is the same potential beyond ``delta`` and keeps the global
  stability argument (its gradient is ``(y - y*) / sqrt(|y - y*|^2 + delta^2)``,
  zero only at the goal).
"""

from __future__ import annotations

import numpy as np

from lfdbench import Interval, InvalidDemonstrationError, Options

from .common import (ACTIVATIONS, DTYPE, NeuralFieldMethod, adam, init_mlp, jax, jnp, mlp,
                     train_full_batch)

POTENTIALS = ("norm", "smooth_norm", "quadratic")
SPEED_EPS = 1e-12


def coupling_masks(n_dims: int, n_layers: int) -> np.ndarray:
    """Alternating 0/1 masks, shape (n_layers, n_dims): 1 marks the coordinates a layer keeps."""
    first = (np.arange(n_dims) % 2).astype(np.float32)
    return np.stack([first if i % 2 == 0 else 1.0 - first for i in range(n_layers)])


def flow(params, masks, x):
    """``phi(x)`` for one state x of shape (n_dims,) through the coupling layers.

    ``params["layers"]`` holds each layer's arrays stacked along a first axis of
    length n_layers (a ``lax.scan`` over layers compiles once, not n_layers times).
    """
    def layer_map(x, layer_and_mask):
        layer, mask = layer_and_mask
        kept = x * mask
        log_s = (layer["scale_out"] @ jnp.cos(layer["freq"] @ kept + layer["phase"])) * (1.0 - mask)
        shift = (layer["shift_out"] @ jnp.cos(layer["freq_t"] @ kept + layer["phase_t"])) \
            * (1.0 - mask)
        return x * jnp.exp(log_s) + shift, None

    return jax.lax.scan(layer_map, x, (params["layers"], masks))[0]


def make_field(masks, potential: str, smoothing: float, speed_act):
    """The field in scaled coordinates, ``(params, x) -> x'`` for one state x of shape (n_dims,)."""

    def latent_and_velocity(params, x):
        y_goal = flow(params, masks, params["goal"])
        def with_value(z):
            y = flow(params, masks, z)
            return y, y

        jac, y = jax.jacfwd(with_value, has_aux=True)(x)
        dy = y - y_goal
        if potential == "norm":
            # as F.normalize; the max inside the root keeps the gradient finite at dy = 0
            grad = dy / jnp.sqrt(jnp.maximum(jnp.dot(dy, dy), SPEED_EPS ** 2))
        elif potential == "smooth_norm":  # Psi = sqrt(|dy|^2 + delta^2): smooth at the goal
            grad = dy / jnp.sqrt(jnp.dot(dy, dy) + smoothing ** 2)
        else:
            grad = dy
        speed = jnp.exp(mlp(params["speed"], x, speed_act)[0]) + SPEED_EPS
        return dy, jnp.linalg.solve(jac, -speed * grad)

    return latent_and_velocity


class SDSEF(NeuralFieldMethod):
    """SDS-EF (Euclideanizing Flows): coupling-layer diffeomorphism to a stable latent gradient system."""

    name = "sdsef"
    display_name = "SDS-EF"
    order = 8
    #: 2: XLA's thread pool has one thread on every machine (common._start_backend_on_one_cpu)
    version = "2"
    reference = ("M. A. Rana, A. Li, D. Fox, B. Boots, F. Ramos and N. Ratliff, 'Euclideanizing "
                 "Flows: Diffeomorphic Reduction for Learning Stable Dynamical Systems', L4DC 2020")
    citations = ("""@inproceedings{rana2020euclideanizing,
  author    = {Rana, Muhammad Asif and Li, Anqi and Fox, Dieter and Boots, Byron and Ramos, Fabio and Ratliff, Nathan},
  title     = {Euclideanizing Flows: Diffeomorphic Reduction for Learning Stable Dynamical Systems},
  booktitle = {Proceedings of the 2nd Conference on Learning for Dynamics and Control},
  series    = {Proceedings of Machine Learning Research},
  volume    = {120},
  pages     = {630--639},
  year      = {2020}
}""",)

    param_constraints = {
        "n_layers": Interval(int, 1, None),
        "n_features": Interval(int, 1, None),
        "length_scale": Interval(float, 0, None, closed="neither"),
        "latent_potential": Options(POTENTIALS),
        "potential_smoothing": Interval(float, 0, None, closed="neither"),
        "speed_hidden": Interval(int, 1, None),
        "n_iter": Interval(int, 1, None),
        "learning_rate": Interval(float, 0, None, closed="neither"),
        "weight_decay": Interval(float, 0, None),
        "clip_norm": Interval(float, 0, None, closed="neither"),
        "subsample": Interval(int, 1, None),
        "seed": [None, Interval(int, 0, None)],
    }

    def __init__(self, n_layers: int = 10, n_features: int = 50, length_scale: float = 0.45,
                 latent_potential: str = "smooth_norm", potential_smoothing: float = 0.02,
                 speed_hidden: int = 100, n_iter: int = 500,
                 learning_rate: float = 1e-3, weight_decay: float = 1e-10, clip_norm: float = 0.1,
                 subsample: int = 16, seed: int | None = None):
        self.n_layers = n_layers
        self.n_features = n_features
        self.length_scale = length_scale
        self.latent_potential = latent_potential
        self.potential_smoothing = potential_smoothing
        self.speed_hidden = speed_hidden
        self.n_iter = n_iter
        self.learning_rate = learning_rate
        self.weight_decay = weight_decay
        self.clip_norm = clip_norm
        self.subsample = subsample
        self.seed = seed

    def _train(self, X, V, key):
        n, d = X.shape
        if d < 2:
            raise InvalidDemonstrationError("SDS-EF's coupling layers need at least 2 dimensions, "
                                            f"got {d}")
        lo, hi = X.min(axis=0), X.max(axis=0)
        if np.any(hi - lo <= 0):
            raise InvalidDemonstrationError("SDS-EF scales each axis by the data's range; an axis "
                                            "on which the training positions do not vary has none")
        scale = 1.0 / (hi - lo)  # the code's LASA loader: x * scale + shift in [-0.5, 0.5]
        shift = -lo * scale - 0.5
        L, m, h = int(self.n_layers), int(self.n_features), int(self.speed_hidden)
        def init(key):
            k_layers, k_speed = jax.random.split(key)
            k_freq, k_phase, k_freq_t, k_phase_t = jax.random.split(k_layers, 4)
            # separate fixed features for the scale and the translation network, as the code
            fixed = {"freq": jax.random.normal(k_freq, (L, m, d), DTYPE) / self.length_scale,
                     "phase": 2 * np.pi * jax.random.uniform(k_phase, (L, m), DTYPE),
                     "freq_t": jax.random.normal(k_freq_t, (L, m, d), DTYPE) / self.length_scale,
                     "phase_t": 2 * np.pi * jax.random.uniform(k_phase_t, (L, m), DTYPE)}
            # zero read-outs: every layer, and so the flow, starts as the identity
            trainable = {"layers": {"scale_out": jnp.zeros((L, d, m), DTYPE),
                                    "shift_out": jnp.zeros((L, d, m), DTYPE)},
                         "speed": init_mlp(k_speed, [d, h, h, 1])}
            return trainable, {"layers": fixed}

        trainable, fixed = jax.jit(init)(key)  # one compile (eager random ops would each compile)
        fixed["goal"] = jnp.asarray(shift, DTYPE)  # the goal, the task's origin, scaled

        point_field = self._point_field(d)
        batched = jax.vmap(lambda p, x: point_field(p, x)[1], in_axes=(None, 0))
        Xs = jnp.asarray(X * scale + shift, DTYPE)
        Vs = jnp.asarray(V * scale, DTYPE)

        def loss(train_p, fixed, Xs, Vs):
            p = _merge(train_p, fixed)
            r = jnp.abs(batched(p, Xs) - Vs)
            return jnp.mean(jnp.where(r < 1.0, 0.5 * r ** 2, r - 0.5))  # SmoothL1, beta 1

        best, training = train_full_batch(
            loss, trainable, (fixed, Xs, Vs), n_iter=self.n_iter,
            optimizer=adam(self.learning_rate, clip_norm=self.clip_norm,
                           weight_decay=self.weight_decay))
        params = _merge(best, fixed)
        params["scale"] = jnp.asarray(scale, DTYPE)
        params["shift"] = jnp.asarray(shift, DTYPE)
        return params, {"axis_scale": scale.tolist(), "axis_shift": shift.tolist(),
                        "training": training,
                        "loss_units": "mean Smooth-L1 (beta 1) of x' in scaled units per second"}

    def _point_field(self, n_dims: int | None = None):
        masks = jnp.asarray(coupling_masks(n_dims or self.n_dims_, int(self.n_layers)))
        return make_field(masks, self.latent_potential, float(self.potential_smoothing),
                          ACTIVATIONS["leaky_relu"])

    def _field_function(self):
        point_field = self._point_field()

        def field(p, X):
            Xs = X * p["scale"] + p["shift"]
            return jax.vmap(lambda x: point_field(p, x)[1])(Xs) / p["scale"]

        return field

    def latent_offset(self, X: np.ndarray) -> np.ndarray:
        """``phi(x) - phi(goal)`` at states in the task's frame.

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims)

        Returns
        -------
        ndarray, shape (n_points, n_dims)
        """
        def make():
            point_field = self._point_field()
            return lambda p, x: point_field(p, x * p["scale"] + p["shift"])[0]

        return self._evaluate("latent_offset", make, X)

    def choices(self) -> dict:
        return {
            "scaling": "each axis to [-0.5, 0.5] over the training positions (the code's LASA "
                       "loader); velocities by the same factors, time in seconds",
            "data": f"every {self.subsample}-th sample of each training demonstration and its "
                    "last; the task's velocities as given (the code smooths with Savitzky-Golay, "
                    "trims slow ends and re-differentiates)",
            "diffeomorphism": f"{self.n_layers} affine coupling layers, alternating masks; scale "
                              f"and translation each a random Fourier feature network of "
                              f"{self.n_features} fixed features cos(Wx + b), W ~ N(0, "
                              f"{self.length_scale}^-2), b ~ U(0, 2pi), learned bias-free "
                              "linear read-out initialised at zero (identity flow)",
            "latent_system": {"norm": "y' = -s(x) (y - y*) / |y - y*| (the code's F.normalize)",
                              "smooth_norm": "y' = -s(x) (y - y*) / sqrt(|y - y*|^2 + "
                                             f"{self.potential_smoothing}^2) (the code's "
                                             "F.normalize, smoothed at the goal)",
                              "quadratic": "y' = -s(x) (y - y*)"}[self.latent_potential]
                             + ", y* = phi(goal); x' = J^-1 y' by a linear solve",
            "speed": f"s(x) = exp(h(x)) + {SPEED_EPS}, h an MLP {self.speed_hidden}-"
                     f"{self.speed_hidden} LeakyReLU(0.01), PyTorch nn.Linear init",
            "loss": "Smooth-L1 (beta 1) on the scaled velocities (nn.SmoothL1Loss)",
            "optimizer": f"Adam lr {self.learning_rate}, weight decay {self.weight_decay}, "
                         f"gradient global norm clipped at {self.clip_norm}, full batch, "
                         f"{self.n_iter} iterations, the iterate of lowest loss kept (the code: "
                         "lr 1e-4, 5000 epochs, stop after 250 without improvement; its loss "
                         "clip at 1e3 is not used)",
            "precision": "float32",
        }


def _merge(trainable: dict, fixed: dict) -> dict:
    return {"layers": {**trainable["layers"], **fixed["layers"]}, "speed": trainable["speed"], "goal": fixed["goal"]}
