"""The task contract.

A task owns its data (train and test demonstrations), its evaluation protocol
and its metrics. The runner asks it what to fit (``fit_sets``), fits one clone
of the method per set, and hands the fitted models back to ``evaluate``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .demos import Demonstration


@dataclass
class EvalResult:
    """What a task's evaluation returns.

    Attributes
    ----------
    metrics : dict
        Metric name -> number (float, int) or string such as ``"7/7"``; a
        metric that cannot be computed is ``None`` with a reason in ``notes``.
    arrays : dict
        Arrays for ``rollouts.npz`` (keys documented by the task).
    details : dict
        Per-demonstration or per-episode values, JSON-serialisable.
    notes : dict
        Metric name -> why it is missing or how it was treated.
    """

    metrics: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)


class Task:
    """Base class of every task plugin.

    Class attributes
    ----------------
    name : str
        Registry name, e.g. ``"lasa"``.
    version : int
        Bumped whenever data or protocol change in a way that changes numbers;
        part of the task id (``lasa/Angle-v2``).
    metric_names : tuple of str
        The metrics ``evaluate`` reports, in table order.
    """

    name: ClassVar[str] = ""
    version: ClassVar[int] = 1
    metric_names: ClassVar[tuple[str, ...]] = ()
    #: metrics where lower is better (for ranks); others are higher-is-better
    lower_is_better: ClassVar[frozenset[str]] = frozenset()
    #: metrics the report tabulates variant by method across a family (default: the first four)
    headline_metrics: ClassVar[tuple[str, ...]] = ()

    @property
    def task_id(self) -> str:
        """Versioned id, e.g. ``"lasa/Angle-v2"``."""
        return f"{self.name}/{self.variant}-v{self.version}"

    @property
    def variant(self) -> str:
        return "default"

    @property
    def n_dims(self) -> int:
        raise NotImplementedError

    def load(self) -> "Task":
        """Read the data; return ``self``."""
        raise NotImplementedError

    def fit_sets(self) -> dict[str, list[Demonstration]]:
        """Named sets of demonstrations, one model fitted per set."""
        raise NotImplementedError

    def evaluate(self, models: dict, *, integrator=None, seed: int = 0) -> EvalResult:
        """Evaluate fitted models (keys as in :meth:`fit_sets`)."""
        raise NotImplementedError

    def write_figures(self, models: dict, result: EvalResult, folder) -> list:
        """Write figures of a run into ``folder``; return their paths."""
        return []

    def fingerprint(self) -> dict[str, Any]:
        """Identify the exact data used (e.g. sha256 of files)."""
        return {}

    def protocol(self) -> dict[str, Any]:
        """The protocol settings, for the run record."""
        return {}
