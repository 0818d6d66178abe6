"""Declared parameter constraints, checked by the plugin base classes.

A plugin lists one constraint (or a list of alternatives) per constructor
parameter in its ``param_constraints`` class attribute, as scikit-learn's
estimators do::

    param_constraints = {
        "degree": Interval(int, 1, None),
        "tau": Interval(float, 0, None, closed="neither"),
        "solver": Options({"CLARABEL", "SCS"}),
        "metric": [None, Matrix()],
    }

``None`` in a list means "or None". :func:`validate_params` raises one
:class:`~lfdbench.ConfigError` line per problem found first, e.g.
``cvfp.degree must be an integer >= 1, got 0``. The constructor's defaults are
the only place a default is written; configs are generated from them.
"""

from __future__ import annotations

import inspect
import math
import numbers
from typing import Any, Callable, ClassVar, Iterable

import numpy as np

from .errors import ConfigError, ContractError


class Constraint:
    """A test of one parameter value, with the words for the error message."""

    description = "valid"

    def is_satisfied_by(self, value) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.description})"


class Interval(Constraint):
    """An integer or real number in an interval (``None`` bounds are open ends).

    Parameters
    ----------
    kind : {int, float}
        ``int`` accepts integers only; ``float`` accepts any real number
        (integers included). Booleans are never numbers here.
    low, high : number or None
    closed : {"both", "left", "right", "neither"}
        Which bounds belong to the interval.
    """

    def __init__(self, kind, low=None, high=None, *, closed: str = "both"):
        if kind not in (int, float):
            raise TypeError("Interval kind must be int or float")
        if closed not in ("both", "left", "right", "neither"):
            raise ValueError(f"closed must be both/left/right/neither, got {closed!r}")
        self.kind, self.low, self.high, self.closed = kind, low, high, closed
        noun = "an integer" if kind is int else "a number"
        parts = []
        if low is not None:
            parts.append((">= " if closed in ("both", "left") else "> ") + f"{low:g}")
        if high is not None:
            parts.append(("<= " if closed in ("both", "right") else "< ") + f"{high:g}")
        self.description = noun + (" " + " and ".join(parts) if parts else "")

    def is_satisfied_by(self, value) -> bool:
        if isinstance(value, (bool, np.bool_)):
            return False
        wanted = numbers.Integral if self.kind is int else numbers.Real
        if not isinstance(value, wanted):
            return False
        if self.kind is float and not math.isfinite(float(value)):
            return False
        if self.low is not None:
            if value < self.low or (value == self.low and self.closed in ("right", "neither")):
                return False
        if self.high is not None:
            if value > self.high or (value == self.high and self.closed in ("left", "neither")):
                return False
        return True


class Options(Constraint):
    """One of a fixed set of values (strings, usually)."""

    def __init__(self, options: Iterable):
        self.options = tuple(options)
        self.description = "one of " + ", ".join(repr(o) for o in self.options)

    def is_satisfied_by(self, value) -> bool:
        return not isinstance(value, (list, dict)) and value in self.options \
            and type(value) in {type(o) for o in self.options}


class Boolean(Constraint):
    description = "true or false"

    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, (bool, np.bool_))


class String(Constraint):
    description = "a string"

    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, str)


class Mapping(Constraint):
    description = "a mapping of settings"

    def is_satisfied_by(self, value) -> bool:
        return isinstance(value, dict) or (hasattr(value, "keys") and hasattr(value, "items"))


class Sequence(Constraint):
    """A list or tuple, optionally of a given length, each item meeting ``item``."""

    def __init__(self, item: Constraint | None = None, *, length: int | None = None,
                 min_length: int = 0):
        self.item, self.length, self.min_length = item, length, min_length
        what = f"a list of {length}" if length is not None else "a list"
        if length is None and min_length:
            what += f" of at least {min_length}"
        self.description = what + (f" items, each {item.description}" if item else " items")

    def is_satisfied_by(self, value) -> bool:
        if isinstance(value, (str, bytes, dict)) or not isinstance(value, (list, tuple)):
            if not (hasattr(value, "__len__") and hasattr(value, "__iter__")) or \
                    isinstance(value, (str, bytes, dict)):
                return False
        items = list(value)
        if self.length is not None and len(items) != self.length:
            return False
        if len(items) < self.min_length:
            return False
        return self.item is None or all(self.item.is_satisfied_by(v) for v in items)


class Matrix(Constraint):
    """A square matrix of finite numbers given as nested lists."""

    description = "a square matrix of finite numbers (nested lists)"

    def is_satisfied_by(self, value) -> bool:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return False
        return arr.ndim == 2 and arr.shape[0] == arr.shape[1] and bool(np.all(np.isfinite(arr)))


class Check(Constraint):
    """Any predicate, with its own description."""

    def __init__(self, predicate: Callable[[Any], bool], description: str):
        self.predicate, self.description = predicate, description

    def is_satisfied_by(self, value) -> bool:
        try:
            return bool(self.predicate(value))
        except Exception:
            return False


def _alternatives(spec) -> list:
    return list(spec) if isinstance(spec, (list, tuple)) else [spec]


def describe(spec) -> str:
    """Words for a constraint or a list of alternatives ("an integer >= 1 or None")."""
    words = ["None" if c is None else c.description for c in _alternatives(spec)]
    return " or ".join(words)


def satisfies(value, spec) -> bool:
    for c in _alternatives(spec):
        if c is None:
            if value is None:
                return True
        elif value is not None and c.is_satisfied_by(value):
            return True
    return False


def validate_params(owner: str, params: dict, constraints: dict) -> None:
    """Raise :class:`ConfigError` for the first parameter that breaks its constraint.

    Parameters
    ----------
    owner : str
        Prefix of the message: the config group, ``"method"`` or ``"task"``, so
        the message names the key as the user typed it (``method.degree=0``).
    params : dict
        Parameter name -> value.
    constraints : dict
        Parameter name -> :class:`Constraint`, ``None`` or a list of them.
    """
    for key, spec in constraints.items():
        if key not in params:
            continue
        value = params[key]
        if not satisfies(value, spec):
            raise ConfigError(f"{owner}.{key} must be {describe(spec)}, got {value!r}")


class Parametrised:
    """What methods and tasks share: parameters stored by the constructor, declared constraints.

    ``config_group`` ("method" or "task") prefixes the error messages, so they name the
    key as the user typed it (``method.degree=0``).
    """

    config_group: ClassVar[str] = ""
    param_constraints: ClassVar[dict] = {}
    #: parameters added after records were published, each with the default that leaves the
    #: plugin exactly as it was before the parameter existed (a test of the plugin's should
    #: prove that). At that default a parameter is left out of the job's identity, so the
    #: published records keep their hashes and folders and are reused; any other value is
    #: part of the identity like every parameter.
    added_params: ClassVar[dict] = {}

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        names = []
        for p in list(sig.parameters.values())[1:]:  # after self
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                raise ContractError(f"{cls.__name__}.__init__ must list its parameters "
                                    f"explicitly (found *{p.name})")
            names.append(p.name)
        return names

    @classmethod
    def default_params(cls) -> dict[str, Any]:
        """The constructor's defaults, by parameter name (the one source of defaults)."""
        sig = inspect.signature(cls.__init__)
        return {name: sig.parameters[name].default for name in cls._param_names()}

    def get_params(self) -> dict[str, Any]:
        """Parameters as given to the constructor."""
        return {k: getattr(self, k) for k in self._param_names()}

    def validate_params(self):
        """Check every parameter against ``param_constraints``; raise ConfigError; return self."""
        validate_params(self.config_group, self.get_params(), type(self).param_constraints)
        return self
