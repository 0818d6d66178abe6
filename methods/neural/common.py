"""What the three neural methods share: data, networks, training, a batched field.

- :func:`training_samples`: every ``subsample``-th sample of each demonstration;
- :func:`init_linear`, :func:`mlp`: dense layers initialised as PyTorch's
  ``nn.Linear`` is (the original codes are PyTorch), and a plain MLP;
- :func:`train_full_batch`: Adam on the whole training set for a fixed number
  of iterations inside one ``jax.lax.scan``, keeping the iterate of lowest
  training loss (both original codes keep their best model);
- :class:`NeuralFieldMethod`: the common ``fit``/``predict`` of a method whose
  field is a jit-compiled JAX function of (parameters, states).

Determinism: every random number comes from ``jax.random.PRNGKey(seed)``, and
training is one compiled XLA program on the CPU, so the same seed gives
bit-identical parameters on the same machine with the same JAX and jaxlib.
XLA does not promise the same bits across CPU types, thread counts or
versions: the CPU backend picks its kernels (and the order of the sums in a
matrix product or a reduction) for the instruction set it finds, and its
thread pool splits the work by its size, which is the number of CPUs the process
may use when the backend starts (NN-BC's and SDD's fits on Angle differed
between 1 and 2 CPUs; ``XLA_FLAGS`` thread settings did not change that). So the
backend is started on one CPU (:func:`_start_backend_on_one_cpu`): its pool has
one thread whatever the machine, the process gets its CPUs back at once, and the
fit info records ``xla_pool_threads``. What is left is the CPU type and versions.

Compilation cache: importing this module points JAX's persistent compilation
cache at ``$LFDBENCH_CACHE/xla`` (default ``~/.cache/lfdbench/xla``), with
JAX's thresholds (1 s of compile time) lowered to zero so that these small
programs are kept too: a sweep compiles each program once (the rollout field
of a method once for every shape and seed; a training program once per shape,
its seeds then load it), also across the forked job processes, which share
the folder. A loaded executable is the one the compile wrote, so the numbers
do not change (``tests/test_neural_methods.py`` checks the parameters bit for bit
with the cache off, cold and warm). ``LFDBENCH_XLA_CACHE=0`` turns it off. Whether
the training program came from the cache is recorded in the fit info.

JAX is imported when a method first uses it, not with this module (it is the plugins'
``preload``): ``jax``, ``jnp`` and ``optax`` here are stand-ins that import the real modules
on their first attribute access, and that first access also sets up the CPU platform and
the cache. Discovering the plugins, which every process start does, then costs no JAX import
(about 1.5-2.5 s); resolving a neural method for a job imports it once per sweep worker.
"""

from __future__ import annotations

import importlib
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from lfdbench import (Demonstration, FitFailed, InvalidDemonstrationError, Method, resolve_seed,
                      validate_demos)

#: the dtype of every parameter and computation (numpy's float32: what jnp.float32 stands for)
DTYPE = np.float32
#: what the neural plugins import only when they run (their ``preload``)
JAX_MODULES = ("jax", "jax.numpy", "optax")


class _OnFirstUse:
    """A module imported on its first attribute access (see the module docstring)."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        _set_up_jax()
        return getattr(importlib.import_module(self._name), attr)


jax, jnp, optax = (_OnFirstUse(name) for name in JAX_MODULES)
CACHE_FOLDER: Path | None = None
_JAX_READY: list = []


def _set_up_jax():
    """Once per process, before JAX computes anything: the CPU platform and the cache."""
    global CACHE_FOLDER
    if _JAX_READY:
        return
    _JAX_READY.append(True)
    import jax as real_jax

    # the CPU is the platform these fits are defined (and pinned for determinism) on; naming
    # it spares every job JAX's probe for a TPU and the log line it prints under Hydra's logging
    real_jax.config.update("jax_platforms", "cpu")
    CACHE_FOLDER = _enable_compilation_cache(real_jax)
    real_jax.monitoring.register_event_listener(_count_cache_event)
    _start_backend_on_one_cpu(real_jax)


#: the size of the XLA CPU backend's thread pool: 1 if lfdbench started the backend, None if
#: it was running before (then it has one thread per CPU the process had at its start)
XLA_POOL_THREADS: int | None = None


def _start_backend_on_one_cpu(real_jax):
    """Start XLA's CPU backend while the process may use one CPU, so that its thread pool (sized
    then, and splitting every reduction by its size) has one thread on every machine."""
    global XLA_POOL_THREADS
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized() or not hasattr(os, "sched_setaffinity"):
        return
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        real_jax.devices()
    finally:
        os.sched_setaffinity(0, cpus)
    XLA_POOL_THREADS = 1


# -- persistent compilation cache ---------------------------------------------------------
def compilation_cache_folder() -> Path | None:
    """Where compiled XLA programs are kept: ``$LFDBENCH_CACHE/xla`` (default
    ``~/.cache/lfdbench/xla``); ``None`` when ``LFDBENCH_XLA_CACHE=0`` turns the cache off."""
    if os.environ.get("LFDBENCH_XLA_CACHE", "1").strip().lower() in ("0", "off", "false", "no"):
        return None
    root = os.environ.get("LFDBENCH_CACHE") or Path.home() / ".cache" / "lfdbench"
    return Path(root) / "xla"


def _enable_compilation_cache(real_jax) -> Path | None:
    folder = compilation_cache_folder()
    if folder is None:
        return None
    real_jax.config.update("jax_compilation_cache_dir", str(folder))
    # JAX keeps only programs that took >= 1 s to compile; the fields compile in less
    real_jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    real_jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return folder


_CACHE_EVENTS = {"/jax/compilation_cache/cache_hits": 0, "/jax/compilation_cache/cache_misses": 0}


def _count_cache_event(event: str, **_):
    if event in _CACHE_EVENTS:
        _CACHE_EVENTS[event] += 1


def _cache_counts() -> tuple[int, int]:
    return (_CACHE_EVENTS["/jax/compilation_cache/cache_hits"],
            _CACHE_EVENTS["/jax/compilation_cache/cache_misses"])


def library_versions() -> dict[str, str]:
    """The versions of the libraries that shape the numbers."""
    import jaxlib

    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "optax": optax.__version__}


# -- data ------------------------------------------------------------------------------
def training_samples(demos: Sequence[Demonstration], subsample: int) -> tuple[np.ndarray, np.ndarray]:
    """Every ``subsample``-th sample of each demonstration (and always its last one).

    Returns
    -------
    X, Xdot : ndarray, shape (n_samples, n_dims)
    """
    xs, vs = [], []
    for d in demos:
        idx = np.arange(0, d.n_steps, int(subsample))
        if idx[-1] != d.n_steps - 1:
            idx = np.append(idx, d.n_steps - 1)
        xs.append(d.x[idx])
        vs.append(d.xdot[idx])
    X, V = np.vstack(xs), np.vstack(vs)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(V))):
        raise InvalidDemonstrationError("demonstrations hold non-finite positions or velocities")
    return X, V


# -- networks ----------------------------------------------------------------------------
def init_linear(key, n_in: int, n_out: int, *, bias: bool = True) -> dict:
    """A dense layer as PyTorch initialises ``nn.Linear``: U(-1/sqrt(n_in), 1/sqrt(n_in)).

    Returns
    -------
    dict with ``W`` of shape (n_out, n_in) and, with ``bias``, ``b`` of shape (n_out,).
    """
    bound = 1.0 / np.sqrt(n_in)
    k_w, k_b = jax.random.split(key)
    layer = {"W": jax.random.uniform(k_w, (n_out, n_in), DTYPE, -bound, bound)}
    if bias:
        layer["b"] = jax.random.uniform(k_b, (n_out,), DTYPE, -bound, bound)
    return layer


def init_mlp(key, sizes: Sequence[int]) -> list[dict]:
    """Layers ``sizes[0] -> sizes[1] -> ... -> sizes[-1]``, each as :func:`init_linear`."""
    keys = jax.random.split(key, len(sizes) - 1)
    return [init_linear(k, a, b) for k, a, b in zip(keys, sizes[:-1], sizes[1:])]


def dense(layer: dict, x):
    """``x @ W.T + b`` for x of shape (..., n_in)."""
    y = x @ layer["W"].T
    return y + layer["b"] if "b" in layer else y


def mlp(layers: list[dict], x, activation: Callable):
    """The MLP's output for x of shape (..., n_in); no activation after the last layer."""
    for layer in layers[:-1]:
        x = activation(dense(layer, x))
    return dense(layers[-1], x)


ACTIVATIONS = {  # looked up when traced, so that this table needs no JAX import
    "relu": lambda x: jax.nn.relu(x),
    "leaky_relu": lambda x: jax.nn.leaky_relu(x, 0.01),  # torch's default slope
    "leaky_relu_0.1": lambda x: jax.nn.leaky_relu(x, 0.1),
    "tanh": lambda x: jnp.tanh(x),
    "elu": lambda x: jax.nn.elu(x),
    "softplus": lambda x: jax.nn.softplus(x),
}


# -- training ----------------------------------------------------------------------------
def adam(learning_rate, *, clip_norm: float | None, weight_decay: float = 0.0):
    """Adam with the gradient's global norm clipped first, and torch-style L2 weight decay."""
    parts = []
    if clip_norm is not None:
        parts.append(optax.clip_by_global_norm(clip_norm))
    if weight_decay:
        parts.append(optax.add_decayed_weights(weight_decay))  # torch Adam: grad += wd * p
    parts.append(optax.adam(learning_rate))
    return optax.chain(*parts)


def train_full_batch(loss_fn: Callable, params, data: tuple, *, n_iter: int,
                     optimizer: optax.GradientTransformation) -> tuple[Any, dict]:
    """Minimise ``loss_fn(params, *data)`` by ``n_iter`` full-batch steps of ``optimizer``.

    The whole loop is one compiled ``lax.scan``; the iterate of lowest loss is kept.
    ``params`` and ``data`` are the program's arguments (not constants folded into it),
    so shapes with the same sample count and all seeds share one compiled program.

    Returns
    -------
    best_params : pytree like ``params``
    info : dict
        ``n_iter``, ``loss_initial``, ``loss_best``, ``best_iteration``,
        ``loss_last``, ``n_nonfinite_losses``, ``seconds_compile``, ``seconds_train``,
        ``compilation_cache`` (``"hit"``: the program was loaded from the persistent
        cache, ``"miss"``: compiled and written to it, ``"off"``).
    """
    n_iter = int(n_iter)

    def step(carry, _, data):
        params, opt_state, best_params, best_loss, best_it, it = carry
        loss, grads = jax.value_and_grad(loss_fn)(params, *data)
        better = loss < best_loss  # False for a NaN loss: the best iterate stays finite
        best_params = jax.tree_util.tree_map(lambda b, p: jnp.where(better, p, b), best_params,
                                             params)
        best_loss = jnp.where(better, loss, best_loss)
        best_it = jnp.where(better, it, best_it)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, opt_state, best_params, best_loss, best_it, it + 1), loss

    # the data are arguments, not constants baked into the program: one program then serves
    # every shape with the same sample count and every seed (the persistent cache's key)
    @jax.jit
    def run(params, data):
        def step_on(carry, x):
            return step(carry, x, data)

        carry = (params, optimizer.init(params), params, jnp.asarray(jnp.inf, DTYPE),
                 jnp.asarray(-1), jnp.asarray(0))
        carry, losses = jax.lax.scan(step_on, carry, None, length=n_iter)
        return carry[2], carry[3], carry[4], losses

    data = jax.tree_util.tree_map(jnp.asarray, tuple(data))
    start = time.perf_counter()
    hits, misses = _cache_counts()
    compiled = run.lower(params, data).compile()
    compile_seconds = time.perf_counter() - start
    hits, misses = _cache_counts()[0] - hits, _cache_counts()[1] - misses
    cache = ("off" if CACHE_FOLDER is None else "hit" if hits else "miss" if misses
             else "not written")
    start = time.perf_counter()
    best_params, best_loss, best_it, losses = compiled(params, data)
    losses = np.asarray(losses, dtype=float)
    info = {"n_iter": n_iter, "loss_initial": float(losses[0]), "loss_best": float(best_loss),
            "best_iteration": int(best_it), "loss_last": float(losses[-1]),
            "n_nonfinite_losses": int(np.sum(~np.isfinite(losses))),
            "seconds_compile": compile_seconds, "seconds_train": time.perf_counter() - start,
            "compilation_cache": cache}
    return best_params, info


def to_numpy(tree):
    """A pytree of JAX arrays as NumPy arrays (picklable without JAX state)."""
    return jax.tree_util.tree_map(lambda a: np.asarray(a), tree)


# -- the plugin base -------------------------------------------------------------------
def _padded_size(n: int) -> int:
    """Batch sizes are padded to powers of two (at least 16) so that the rollouts,
    whose batches shrink as starts reach the goal, compile only a few shapes."""
    return max(16, 1 << (int(n) - 1).bit_length())


def _padded_call(fn, params, X: np.ndarray, n_dims: int) -> np.ndarray:
    """``fn(params, X)`` on X padded with zero rows to :func:`_padded_size`; float64 out."""
    n = len(X)
    if n == 0:
        return np.empty((0, n_dims))
    padded = np.zeros((_padded_size(n), n_dims), dtype=np.float32)
    padded[:n] = X
    return np.asarray(fn(params, padded), dtype=float)[:n]


class NeuralFieldMethod(Method):
    """Common ``fit`` and ``predict`` of a field ``f(params, X)`` written in JAX.

    A subclass defines :meth:`_train` (positions and velocities in the task's
    frame, a PRNG key -> parameters as a pytree of arrays and fit diagnostics)
    and :meth:`_field_function` (a pure function ``(params, X) -> Xdot``, X of
    shape (n_points, n_dims), in the task's units, built from the
    hyper-parameters), plus ``subsample`` and ``seed`` parameters.
    """

    preload = JAX_MODULES

    def fit(self, demos: Sequence[Demonstration]) -> "NeuralFieldMethod":
        """Train on the demonstrations (goal at the origin of their frame).

        Parameters
        ----------
        demos : sequence of Demonstration
            ``x`` and ``xdot`` of shape (n_steps, n_dims).

        Raises
        ------
        InvalidDemonstrationError
            Too few samples, or non-finite ones.
        FitFailed
            Every training loss was non-finite.
        """
        start = time.perf_counter()
        self.validate_params()
        demos = validate_demos(demos)
        for key in [k for k in vars(self) if k.endswith("_") and not k.startswith("_")]:
            delattr(self, key)
        self.__dict__.pop("_compiled", None)
        self.__dict__.pop("_compiled_extra", None)
        X, V = training_samples(demos, self.subsample)
        if len(X) < 2:
            raise InvalidDemonstrationError(f"{self.label()} needs at least 2 training samples, "
                                            f"got {len(X)}")
        seed = resolve_seed(self.seed)
        params, info = self._train(X, V, jax.random.PRNGKey(seed))
        training = info.get("training", {})
        if not np.isfinite(training.get("loss_best", np.nan)):
            raise FitFailed("nonfinite", f"{self.label()} training produced no finite loss",
                            info)
        self.n_dims_ = int(X.shape[1])
        self.params_ = to_numpy(params)
        info.update({"n_samples": int(len(X)), "seed": seed, "dtype": "float32",
                     "libraries": library_versions(), "xla_pool_threads": XLA_POOL_THREADS,
                     "seconds": time.perf_counter() - start})
        self.fit_info_ = info
        return self

    def _train(self, X: np.ndarray, V: np.ndarray, key) -> tuple[Any, dict]:
        raise NotImplementedError

    def _field_function(self) -> Callable:
        raise NotImplementedError

    def _compiled_field(self):
        """The jit-compiled field and the parameters on the device, built once per model."""
        compiled = self.__dict__.get("_compiled")
        if compiled is None:
            params = jax.tree_util.tree_map(jnp.asarray, self.params_)
            compiled = (jax.jit(self._field_function()), params)
            self._compiled = compiled
        return compiled

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Velocities at states.

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims)

        Returns
        -------
        ndarray, shape (n_points, n_dims), float64 (computed in float32)
        """
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.ndim != 2 or X.shape[1] != self.n_dims_:
            raise ValueError(f"{self.label()} expects states of shape (n_points, {self.n_dims_}), "
                             f"got {X.shape}")
        field, params = self._compiled_field()
        return _padded_call(field, params, X, self.n_dims_)

    def _evaluate(self, key: str, make_point_fn: Callable, X: np.ndarray) -> np.ndarray:
        """``vmap(make_point_fn())(params, x)`` at states X of shape (n_points, n_dims) in
        the task's frame, jit-compiled once per model and ``key`` (padded like ``predict``)."""
        self._check_fitted()
        X = np.atleast_2d(np.asarray(X, dtype=float))
        cache = self.__dict__.setdefault("_compiled_extra", {})
        if key not in cache:
            point = make_point_fn()
            cache[key] = jax.jit(jax.vmap(point, in_axes=(None, 0)))
        _, params = self._compiled_field()
        return _padded_call(cache[key], params, X, self.n_dims_)

    def __getstate__(self):
        state = dict(self.__dict__)
        # compiled functions and device arrays do not pickle
        state.pop("_compiled", None)
        state.pop("_compiled_extra", None)
        return state
