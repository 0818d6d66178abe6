"""Hydra's basic sweeper without its second composition of every job.

Before a sweep starts, lfdbench's callback (:func:`lfdbench.validate.check_sweep`) composes
every job and reports every problem at once. Hydra's ``BasicSweeper`` then composes each job
again, from scratch, to check the batch, one after the other before the first job starts
(about 0.17 s CPU a job: 25 s for ``lasa_all``'s 150, ``benchmarks/bench_sweep_overhead.py``), and the launcher
composes it once more to run it. This sweeper is the basic one (same parameters, same jobs in
the same order) minus that second composition, for the jobs ``check_sweep`` has passed; a
batch it has not seen (the callback left out of the config) is checked as Hydra does.
Selected by ``conf/hydra/sweeper/lfdbench.yaml``, the default.
"""

from __future__ import annotations

from typing import Dict, Optional

from hydra.plugins.sweeper import Sweeper


class CheckedSweeper(Sweeper):
    """``BasicSweeper`` that trusts :func:`lfdbench.validate.check_sweep` for the jobs it checked.

    A wrapper, not a subclass: Hydra's plugin scan executes its core plugins' modules again, so
    a subclass of the ``BasicSweeper`` imported here would fail the ``super(BasicSweeper, self)``
    in its ``__init__`` (the name then means a new class).
    """

    def __init__(self, max_batch_size: Optional[int] = None,
                 params: Optional[Dict[str, str]] = None) -> None:
        from hydra._internal.core_plugins import basic_sweeper

        super().__init__()
        self._basic = basic_sweeper.BasicSweeper(max_batch_size=max_batch_size, params=params)
        self._basic.validate_batch_is_legal = self.validate_batch_is_legal

    def setup(self, *, hydra_context, task_function, config) -> None:
        self._basic.setup(hydra_context=hydra_context, task_function=task_function, config=config)
        self.hydra_context, self.config = hydra_context, config

    def sweep(self, arguments):
        return self._basic.sweep(arguments)

    def validate_batch_is_legal(self, batch) -> None:
        from lfdbench.validate import sweep_jobs_checked

        if not sweep_jobs_checked(batch):
            super().validate_batch_is_legal(batch)
