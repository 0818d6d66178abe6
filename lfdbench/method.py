"""The method contract.

A method learns a vector field x' = f(x) (or, if time-indexed, a trajectory
generator) from demonstrations. The contract follows scikit-learn estimators:

- the constructor only stores its keyword arguments as attributes of the same
  name (no validation, no computation);
- ``fit(demos)`` learns and returns ``self``; learned attributes end in ``_``;
- ``predict(X)`` maps a batch of states, shape ``(n_points, n_dims)``, to
  velocities of the same shape, vectorised;
- ``rollout(x0, t)`` integrates a batch of starts with the harness integrator
  (time-indexed methods such as DMP override it);
- ``save(path)`` / :func:`lfdbench.load_model` round-trip a fitted model;
- ``skip(task)`` answers ``(skip, reason)`` for tasks the method cannot do.

``lfdbench check-method NAME`` checks all of this by machine
(:mod:`lfdbench.checks`).
"""

from __future__ import annotations

import abc
import io
import pickle
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np

from .demos import Demonstration
from .errors import ContractError, LfdBenchError
from .params import Parametrised

MODEL_FORMAT = "lfdbench-model-1"


class NotFittedError(LfdBenchError, AttributeError):
    """``predict`` or ``rollout`` was called before ``fit``."""


class Method(Parametrised, abc.ABC):
    """Base class of every method plugin.

    Class attributes
    ----------------
    name : str
        Registry name, e.g. ``"cvfp"`` (defaults to the module name).
    display_name : str
        How tables and figures name the method, e.g. ``"CVF-P"`` (default: ``name``).
    order : int or None
        Column order in tables (lower first; ``None``: after the ordered ones, by name).
    param_constraints : dict
        Parameter name -> constraint (:mod:`lfdbench.params`), one per
        constructor parameter; checked by :meth:`validate_params` and by
        ``lfdbench check-method``. The constructor's defaults are the only
        place a default is written: configs are generated from them.
    version : str
        Version of the plugin's algorithm; recorded in every run record.
    time_indexed : bool
        True for methods that produce trajectories in time rather than a
        state-feedback field (DMP). Such methods override :meth:`rollout`, and
        their ``predict`` may raise ``NotImplementedError``.
    reference : str
        The paper the implementation follows, in one line.
    citations : tuple of str
        BibTeX entries to cite when the method is used (its paper first); recorded
        with their keys in every run record and printed by ``lfdbench cite``.
    preload : tuple of str
        Modules the plugin imports only inside ``fit`` / ``predict`` (heavy
        libraries, kept out of every process start: ``lfdbench list`` and the
        configs need only the class). Resolving the plugin for a job
        (:func:`lfdbench.registry.get_class`) imports them, so a sweep worker
        loads them once and every job it forks inherits them; one that is not
        installed lists the plugin as unavailable, with the reason.
    """

    config_group: ClassVar[str] = "method"
    name: ClassVar[str] = ""
    display_name: ClassVar[str] = ""
    order: ClassVar[int | None] = None
    version: ClassVar[str] = "1"
    time_indexed: ClassVar[bool] = False
    reference: ClassVar[str] = ""
    citations: ClassVar[tuple[str, ...]] = ()
    preload: ClassVar[tuple[str, ...]] = ()

    # -- parameters (lfdbench.params.Parametrised) ---------------------------
    @classmethod
    def label(cls) -> str:
        """Display name for tables."""
        return cls.display_name or cls.name or cls.__name__

    def set_params(self, **params) -> "Method":
        valid = set(self._param_names())
        for k, v in params.items():
            if k not in valid:
                raise ContractError(f"{type(self).__name__} has no parameter {k!r}")
            setattr(self, k, v)
        return self

    def clone(self) -> "Method":
        """A new, unfitted method with the same hyper-parameters."""
        return type(self)(**self.get_params())

    # -- learning ----------------------------------------------------------
    @abc.abstractmethod
    def fit(self, demos: Sequence[Demonstration]) -> "Method":
        """Learn from demonstrations; return ``self``.

        Parameters
        ----------
        demos : sequence of Demonstration
            Each with ``t`` (n_steps,), ``x`` and ``xdot`` (n_steps, n_dims).
        """
        raise NotImplementedError

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Velocities at states.

        Parameters
        ----------
        X : ndarray, shape (n_points, n_dims)

        Returns
        -------
        ndarray, shape (n_points, n_dims)
        """
        raise NotImplementedError

    def rollout(self, x0: np.ndarray, t: np.ndarray, *, goal=None, goal_radius: float | None = None,
                bound: float | None = None, integrator=None) -> list:
        """Integrate x' = f(x) from a batch of starts.

        Parameters
        ----------
        x0 : ndarray, shape (n_starts, n_dims)
        t : ndarray, shape (n_steps,)
            Output times, starting at 0.
        goal : ndarray, shape (n_dims,), optional
            Centre of the goal ball (default: the origin).
        goal_radius : float, optional
            Stop each rollout at the first output time within this distance
            of the goal.
        bound : float, optional
            Stop and mark a rollout whose norm exceeds this (divergence).
        integrator : lfdbench.integrate.IntegratorSettings, optional

        Returns
        -------
        list of lfdbench.integrate.Trajectory, one per start.
        """
        from .integrate import integrate_field

        self._check_fitted()
        poly = self.polynomial() if callable(self.polynomial) else None
        compiled = self.compiled_field() if callable(self.compiled_field) else None
        # checked once here, not on each of the integrator's ~1e3 predict calls
        self._fitted_checked = True
        try:
            return integrate_field(self.predict, x0, t, goal=goal, goal_radius=goal_radius,
                                   bound=bound, settings=integrator,
                                   jac=self.jacobian if callable(self.jacobian) else None,
                                   polynomial=poly, compiled_field=compiled)
        finally:
            del self._fitted_checked

    #: optional: a method whose field has an analytic Jacobian defines
    #: ``jacobian(X) -> ndarray (n_points, n_dims, n_dims)``; :meth:`rollout` hands it to the
    #: integrator, whose implicit (stiff) fallback then needs no finite differences
    jacobian = None
    #: optional: a method whose fitted field is a polynomial defines ``polynomial() ->
    #: lfdbench.integrate.Polynomial`` (exponents, coefficients, input and output scale),
    #: the same field as ``predict``; :meth:`rollout` hands it to the integrator, which then
    #: runs the explicit RK45 solve compiled (scipy's algorithm, the same results to
    #: rounding; see the README's "Integrator")
    polynomial = None
    #: optional: a method whose field and Jacobian exist as compiled functions defines
    #: ``compiled_field() -> lfdbench.integrate.CompiledField`` (numba cfuncs of
    #: ``lfdbench.compiled.field_signatures()`` and the fitted numbers they read, the same
    #: field as ``predict`` and ``jacobian`` to rounding); :meth:`rollout` hands it to the
    #: integrator, whose RK45 and BDF fallback then run compiled (a polynomial needs no such
    #: hook)
    compiled_field = None

    def skip(self, task) -> tuple[bool, str | None]:
        """Whether to skip ``task``, and why (benchopt's hook)."""
        return False, None

    def write_figures(self, demos: Sequence[Demonstration], folder) -> list[Path]:
        """Figures of the fitted model itself (e.g. a field plot) into ``folder``.

        Called by the runner after the task's own figures, with the
        demonstrations the model was fitted on; return the paths written.
        The default draws ``field.png`` (:func:`lfdbench.plot_field`) for a
        2-D state-feedback field, and nothing otherwise.
        """
        demos = list(demos)
        if self.time_indexed or not demos or demos[0].n_dims != 2:
            return []
        from .figures import plot_field

        return [plot_field(self, demos, Path(folder) / "field.png")]

    def choices(self) -> dict[str, Any]:
        """Choices the method's paper leaves open, as made by this plugin.

        Recorded in the run record beside the hyper-parameters.
        """
        return {}

    # -- fitted state ------------------------------------------------------
    def is_fitted(self) -> bool:
        return any(k.endswith("_") and not k.startswith("_") for k in vars(self))

    #: True while :meth:`rollout` runs (it checked fittedness once for all predict calls)
    _fitted_checked = False

    def _check_fitted(self):
        if self._fitted_checked:
            return
        if not self.is_fitted():
            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit(demos) first")

    def fit_info(self) -> dict[str, Any]:
        """Diagnostics of the last fit (solver status, iterations, ...)."""
        return dict(getattr(self, "fit_info_", {}) or {})

    def save(self, path) -> Path:
        """Write the fitted model to ``path`` atomically (pickle with a header).

        Load it with :func:`lfdbench.load_model`.
        """
        from .records import atomic_write_bytes

        self._check_fitted()
        buf = io.BytesIO()
        pickle.dump({"format": MODEL_FORMAT, "method": self.name or type(self).__name__,
                     "version": self.version, "params": self.get_params(), "model": self},
                    buf, protocol=pickle.HIGHEST_PROTOCOL)
        return atomic_write_bytes(path, buf.getvalue())

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"


def resolve_seed(seed) -> int:
    """A method's ``seed`` parameter as an integer.

    ``None`` means "the job's seed": the runner fills it in (see
    ``lfdbench.runner``); a method used on its own then seeds with 0.
    """
    return 0 if seed is None else int(seed)


def load_model(path) -> Method:
    """Load a model written by :meth:`Method.save`.

    Only load files you trust: the format is a Python pickle.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            payload = pickle.load(fh)
    except FileNotFoundError:
        raise LfdBenchError(f"no model file at {path}") from None
    except Exception as exc:  # truncated or foreign file
        raise LfdBenchError(f"{path} is not a readable lfdbench model: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise LfdBenchError(f"{path} is not an lfdbench model file ({MODEL_FORMAT})")
    model = payload["model"]
    if not isinstance(model, Method):
        raise LfdBenchError(f"{path} does not hold an lfdbench Method")
    return model
