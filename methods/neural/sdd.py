"""SDD: stable deep dynamics (Manek and Kolter, "Learning Stable Deep Dynamics Models", NeurIPS 2019).

A nominal field ``f_hat`` (an MLP) is projected onto the half-space in which a
learned Lyapunov function V decreases at rate ``alpha``::

    f(x) = f_hat(x) - grad V(x) * relu(grad V(x) . f_hat(x) + alpha V(x)) / |grad V(x)|^2,

so that ``dV/dt = grad V . f <= -alpha V`` everywhere. V is positive definite
with its only minimum at the goal (the origin of the task's frame), built as
in the paper (Section 3.2)::

    V(x) = sigma(g(x) - g(0)) + eps |x|^2,

with g an input-convex neural network (ICNN) and sigma the rectified Huber
unit (a smoothed ReLU: 0 below 0, ``x^2 / 2d`` on [0, d], ``x - d/2`` above),
so V is continuously differentiable, convex, zero only at the goal and
radially unbounded: every solution converges to the goal for any parameters.
Both networks are trained together by the mean squared error between the
projected field and the demonstrated velocities.

Sizes and settings follow the authors' code (``locuslab/stable_dynamics``,
``models/stabledynamics.py``, the ``PSD-REHU`` Lyapunov function): f_hat an
MLP d-100-100-d with ReLU; g an ICNN d-60-60-1 whose hidden layers are
``z_{i+1} = act(W_i x + b_i + softplus(U_i) z_i / n_{i+1})`` (``softplus`` keeps
the z-weights positive, hence convexity; ``act`` a ReHU with ``d = 0.01``), the
first ``z_1 = act(W_0 x + b_0)``, the output layer linear; the outer sigma a
ReHU with ``d = 1``; ``eps = 0.01``; ``alpha = 0.01``; Adam at learning rate
1e-3; PyTorch-style initialisation. The state is scaled by one number (the
largest training distance from the goal) so that these constants, which the
code uses on states of order one, keep their meaning; alpha is then in 1/s.
At the goal itself (``grad V = 0``, where the projection is 0/0) the field is
``f_hat``'s value times 0: the goal is an equilibrium.

Budget (recorded; each a parameter): every 4th sample of the task's
demonstrations (~1,000 for four LASA demonstrations) in one full batch, 2,000
Adam iterations without gradient clipping (the code: 1,000 epochs of batches of
2,000 on its pendulum data), the iterate of lowest loss kept. The certified rate
``alpha = 0.01`` 1/s is the code's default and slow on LASA's time scale (a
demonstration lasts a few seconds): where the nominal field is wrong, off the
data, a rollout may only crawl down V, so grid rollouts can end the 30 T horizon
outside the goal ball while V still decreases.
"""

from __future__ import annotations

import numpy as np

from lfdbench import Interval

from .common import (DTYPE, NeuralFieldMethod, adam, init_linear, init_mlp, jax, jnp, mlp,
                     train_full_batch)


def rehu(x, d: float):
    """Rectified Huber unit: 0 for x < 0, x^2 / (2d) on [0, d], x - d/2 above."""
    return jnp.where(x <= 0, 0.0, jnp.where(x <= d, x * x / (2 * d), x - d / 2))


def init_icnn(key, sizes) -> dict:
    """ICNN weights: ``W`` from x into every layer, ``U`` between hidden layers, biases."""
    n = len(sizes) - 1
    keys = jax.random.split(key, 2 * n)
    W = [init_linear(keys[i], sizes[0], sizes[i + 1]) for i in range(n)]
    # torch's kaiming_uniform(a=sqrt 5) on an (out, in) matrix: U(-1/sqrt(in), 1/sqrt(in))
    U = [init_linear(keys[n + i], sizes[i + 1], sizes[i + 2], bias=False)["W"]
         for i in range(n - 1)]
    return {"W": W, "U": U}


def icnn(params, x, act):
    """g(x) for one state x of shape (n_dims,): convex in x."""
    W, U = params["W"], params["U"]
    z = act(W[0]["W"] @ x + W[0]["b"])
    for Wi, Ui in zip(W[1:-1], U[:-1]):
        z = act(Wi["W"] @ x + Wi["b"] + jax.nn.softplus(Ui) @ z / Ui.shape[0])
    return (W[-1]["W"] @ x + W[-1]["b"] + jax.nn.softplus(U[-1]) @ z / U[-1].shape[0])[0]


def lyapunov(params, x, *, eps: float, inner_rehu: float, outer_rehu: float):
    """V(x) = ReHU_outer(g(x) - g(0)) + eps |x|^2 for one scaled state x, shape (n_dims,)."""
    act = lambda v: rehu(v, inner_rehu)
    g0 = icnn(params["V"], jnp.zeros_like(x), act)
    return rehu(icnn(params["V"], x, act) - g0, outer_rehu) + eps * jnp.dot(x, x)


def make_field(alpha: float, **v_kw):
    """The projected field for one scaled state, ``(params, x) -> (V(x), f(x))``."""

    def point(params, x):
        v, grad = jax.value_and_grad(lambda z: lyapunov(params, z, **v_kw))(x)
        f_hat = mlp(params["f"], x, jax.nn.relu)
        norm2 = jnp.dot(grad, grad)
        safe = jnp.where(norm2 > 0, norm2, 1.0)
        step = jax.nn.relu(jnp.dot(grad, f_hat) + alpha * v) / safe
        f = jnp.where(norm2 > 0, f_hat - grad * step, 0.0 * f_hat)
        return v, f

    return point


class SDD(NeuralFieldMethod):
    """Stable deep dynamics: an MLP field projected to decrease a learned ICNN Lyapunov function."""

    name = "sdd"
    display_name = "SDD"
    order = 9
    #: 2: XLA's thread pool has one thread on every machine (common._start_backend_on_one_cpu)
    version = "2"
    reference = ("G. Manek and J. Z. Kolter, 'Learning Stable Deep Dynamics Models', NeurIPS 2019")
    citations = ("""@inproceedings{manek2019stable,
  author    = {Manek, Gaurav and Kolter, J. Zico},
  title     = {Learning Stable Deep Dynamics Models},
  booktitle = {Advances in Neural Information Processing Systems 32},
  pages     = {11128--11136},
  year      = {2019}
}""",)

    param_constraints = {
        "hidden": Interval(int, 1, None),
        "lyapunov_hidden": Interval(int, 1, None),
        "alpha": Interval(float, 0, None),
        "eps": Interval(float, 0, None, closed="neither"),
        "inner_rehu": Interval(float, 0, None, closed="neither"),
        "outer_rehu": Interval(float, 0, None, closed="neither"),
        "n_iter": Interval(int, 1, None),
        "learning_rate": Interval(float, 0, None, closed="neither"),
        "clip_norm": [None, Interval(float, 0, None, closed="neither")],
        "subsample": Interval(int, 1, None),
        "seed": [None, Interval(int, 0, None)],
    }

    def __init__(self, hidden: int = 100, lyapunov_hidden: int = 60, alpha: float = 0.01,
                 eps: float = 0.01, inner_rehu: float = 0.01, outer_rehu: float = 1.0,
                 n_iter: int = 2000, learning_rate: float = 1e-3, clip_norm: float | None = None,
                 subsample: int = 4, seed: int | None = None):
        self.hidden = hidden
        self.lyapunov_hidden = lyapunov_hidden
        self.alpha = alpha
        self.eps = eps
        self.inner_rehu = inner_rehu
        self.outer_rehu = outer_rehu
        self.n_iter = n_iter
        self.learning_rate = learning_rate
        self.clip_norm = clip_norm
        self.subsample = subsample
        self.seed = seed

    def _v_kw(self) -> dict:
        return {"eps": float(self.eps), "inner_rehu": float(self.inner_rehu),
                "outer_rehu": float(self.outer_rehu)}

    def _train(self, X, V, key):
        d = X.shape[1]
        scale = float(np.max(np.linalg.norm(X, axis=1)))
        if not scale > 0:
            raise ValueError("SDD needs demonstrations that move away from the goal")
        h, hv = int(self.hidden), int(self.lyapunov_hidden)

        def init(key):
            k_f, k_v = jax.random.split(key)
            return {"f": init_mlp(k_f, [d, h, h, d]), "V": init_icnn(k_v, [d, hv, hv, 1])}

        params = jax.jit(init)(key)  # one compile (eager random ops would each compile)
        point = make_field(float(self.alpha), **self._v_kw())
        batched = jax.vmap(lambda p, x: point(p, x)[1], in_axes=(None, 0))
        Xs, Vs = jnp.asarray(X / scale, DTYPE), jnp.asarray(V / scale, DTYPE)

        def loss(p, Xs, Vs):
            return jnp.mean((batched(p, Xs) - Vs) ** 2)  # nn.MSELoss: mean over all entries

        best, training = train_full_batch(
            loss, params, (Xs, Vs), n_iter=self.n_iter,
            optimizer=adam(self.learning_rate, clip_norm=self.clip_norm))
        best["scale"] = jnp.asarray(scale, DTYPE)
        return best, {"scale": scale, "training": training,
                      "loss_units": "mean squared entry of x' - x'_demo, in (scale / s)^2"}

    def _field_function(self):
        point = make_field(float(self.alpha), **self._v_kw())

        def field(p, X):
            return jax.vmap(lambda x: point(p, x)[1])(X / p["scale"]) * p["scale"]

        return field

    def lyapunov_values(self, X: np.ndarray) -> np.ndarray:
        """The learned V at states in the task's frame (V of the scaled state).

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims)

        Returns
        -------
        ndarray, shape (n_points,)
        """
        v_kw = self._v_kw()
        return self._evaluate("lyapunov", lambda: lambda p, x: lyapunov(p, x / p["scale"], **v_kw),
                              X)

    def choices(self) -> dict:
        return {
            "scaling": "positions and velocities / the largest training distance from the goal "
                       "(isotropic; time in seconds, so alpha is in 1/s)",
            "data": f"every {self.subsample}-th sample of each training demonstration and its "
                    "last; velocities as given by the task",
            "nominal_field": f"MLP {self.hidden}-{self.hidden} ReLU (the code's fhat), PyTorch "
                             "nn.Linear init",
            "lyapunov": f"V = ReHU_{self.outer_rehu}(g(x) - g(0)) + {self.eps} |x|^2 (the code's "
                        f"PSD-REHU), g an ICNN {self.lyapunov_hidden}-{self.lyapunov_hidden}-1 "
                        f"with ReHU_{self.inner_rehu} activations and softplus(U) z / n hidden "
                        "couplings",
            "projection": f"f = f_hat - grad V relu(grad V . f_hat + {self.alpha} V) / |grad V|^2;"
                          " at grad V = 0 (the goal) f = 0",
            "loss": "mean squared error of the projected field (nn.MSELoss)",
            "optimizer": f"Adam lr {self.learning_rate}, full batch, {self.n_iter} iterations"
                         + (f", gradient global norm clipped at {self.clip_norm}"
                            if self.clip_norm else ", no clipping (as the code)")
                         + "; the iterate of lowest loss kept (the code keeps checkpoints per "
                           "epoch)",
            "precision": "float32",
        }
