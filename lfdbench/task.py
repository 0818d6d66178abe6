"""The task contract.

A task owns its data (train and test demonstrations), its evaluation protocol
and its metrics. The runner asks it what to fit (``fit_sets``), fits one clone
of the method per set, and hands the fitted models back to ``evaluate``.
"""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from .demos import Demonstration
from .errors import ContractError
from .params import Parametrised


@dataclass(frozen=True)
class MetricSpec:
    """How a task's metric is read: its unit, scale, direction and table label.

    Attributes
    ----------
    name : str
        Key in ``EvalResult.metrics`` and in run records.
    unit : str
        Unit of the recorded value ("mm", "s", "rad", "m"; "" for counts and ratios).
    direction : {"lower", "higher", "none"}
        Which way is better (used for ranks); "none" for descriptive numbers.
    scale : float
        Tables print ``value / scale`` and say so in the row label (the seed
        paper prints GridDTWD in units of 1e4).
    display : str
        Row label (default: ``name``).
    headline : bool
        Tabulated variant by method across a family of task variants.
    plot : bool
        Drawn per variant and method (a bar figure) in the family summary.
    digits : str
        Format for table cells, e.g. ``".2f"`` (default) or ``".3g"`` for times.
    description : str
        One line on what it measures.
    """

    name: str
    unit: str = ""
    direction: str = "lower"
    scale: float = 1.0
    display: str = ""
    headline: bool = False
    plot: bool = False
    digits: str = ".2f"
    description: str = ""

    def __post_init__(self):
        if self.direction not in ("lower", "higher", "none"):
            raise ContractError(f"metric {self.name}: direction must be lower, higher or none")
        if not self.scale > 0:
            raise ContractError(f"metric {self.name}: scale must be positive")

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ReferenceTable:
    """Published numbers for one task variant, printed beside ours.

    Attributes
    ----------
    source : str
        Where the numbers come from, e.g. ``"El Khadir et al. 2019, Table 1"``.
    columns : dict
        Method name -> {metric name -> cell as published, in the metric's
        display units (value / scale)}.
    settings : dict
        Method name -> the parameters the published column was made with; the
        report puts the column beside the run whose parameters include these
        (an empty dict matches any run of that method).
    notes : str
        Anything a reader needs to compare fairly.
    label : str
        Column suffix in tables: ``"CVF-P (paper)"``.
    names : dict
        Method name -> the name the source prints (used for a method with no run).
    """

    source: str
    columns: dict
    settings: dict = field(default_factory=dict)
    notes: str = ""
    label: str = "paper"
    names: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"source": self.source, "columns": self.columns, "settings": self.settings,
                "notes": self.notes, "label": self.label, "names": self.names}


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


class Task(Parametrised, abc.ABC):
    """Base class of every task plugin.

    The constructor only stores its keyword arguments (as for methods); its
    defaults are the task's config.

    Class attributes
    ----------------
    name : str
        Registry name, e.g. ``"lasa"``.
    display_name : str
        How pages name the task (default: ``name``).
    version : int
        Bumped whenever data or protocol change in a way that changes numbers;
        part of the task id (``lasa/Angle-v2``).
    metrics : tuple of MetricSpec
        The metrics ``evaluate`` reports, in table order, each with its unit,
        scale and direction. Recorded in every run record: the report builds
        its tables from these alone.
    param_constraints : dict
        Parameter name -> constraint (:mod:`lfdbench.params`).
    table_note : str
        A sentence for the head of every table of this task (e.g. the protocol it follows).
    citations : tuple of str
        BibTeX entries to cite when the task is used: its protocol's paper and its
        data sets (recorded with their keys; ``lfdbench cite``).
    data_licence : str
        Where the task's data (and models) come from and under which licence, as far
        as it can be determined ("" if not stated).
    preload : tuple of str
        Modules imported only when the task runs, imported when it is resolved for
        a job (as :class:`~lfdbench.Method`'s ``preload``).
    """

    config_group: ClassVar[str] = "task"
    name: ClassVar[str] = ""
    display_name: ClassVar[str] = ""
    version: ClassVar[int] = 1
    metrics: ClassVar[tuple[MetricSpec, ...]] = ()
    table_note: ClassVar[str] = ""
    citations: ClassVar[tuple[str, ...]] = ()
    data_licence: ClassVar[str] = ""
    preload: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def metric_names(cls) -> tuple[str, ...]:
        return tuple(m.name for m in cls.metrics)

    @classmethod
    def headline_metrics(cls) -> tuple[str, ...]:
        """Metrics tabulated variant by method (default: the first four)."""
        marked = tuple(m.name for m in cls.metrics if m.headline)
        return marked or cls.metric_names()[:4]

    def reference_table(self) -> ReferenceTable | None:
        """Published numbers for this variant (e.g. the seed paper's Table 1 on Angle)."""
        return None

    def describe(self) -> dict[str, Any]:
        """What the report needs to print this task's runs: recorded in every run record."""
        from .citations import plugin_citations

        ref = self.reference_table()
        return {"display_name": self.display_name or self.name,
                "metrics": [m.as_dict() for m in self.metrics],
                "table_note": self.table_note,
                "reference": ref.as_dict() if ref is not None else None,
                "citations": plugin_citations(type(self)),
                "data_licence": self.data_licence}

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

    @abc.abstractmethod
    def load(self) -> "Task":
        """Read the data; return ``self``."""
        raise NotImplementedError

    @abc.abstractmethod
    def fit_sets(self) -> dict[str, list[Demonstration]]:
        """Named sets of demonstrations, one model fitted per set."""
        raise NotImplementedError

    @abc.abstractmethod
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
