"""hydra-submitit-launcher's SLURM launcher, made to resume sweeps and to outlive lost jobs.

Two things the stock launcher does that a benchmark sweep cannot afford:

- a rerun resubmits every job of the grid: finished ones return their record in seconds, but
  each still waits for a SLURM slot. Here a job whose folder holds a record the run would
  reuse (the runner's own rule, ``force`` and ``retry_failed`` included) is not submitted;
- a job that ends without a result (cancelled while pending, killed for memory, a failed
  node) makes ``results()`` raise ``UncompletedJobError`` and the sweep command stop with a
  traceback while the other jobs run on unwatched. Here it is told to the end-of-sweep
  callback (no record: the next run redoes it), the other jobs are waited for, the report is
  written, and the command exits with code 7.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Sequence

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import (
    SlurmLauncher as SubmititSlurmLauncher,
)
from omegaconf import OmegaConf

log = logging.getLogger(__name__)

#: launcher keys that go to submitit's executor itself, not to its job parameters
_EXECUTOR_KEYS = ("submitit_folder", "max_num_timeout")


class SlurmLauncher(SubmititSlurmLauncher):
    """Submit only the jobs that need running; wait for all; never stop on a lost job."""

    def launch(self, job_overrides: Sequence[Sequence[str]],
               initial_job_idx: int) -> Sequence[JobReturn]:
        from lfdbench import progress
        from lfdbench.app import _job_cfg_from_root, progress_line
        from lfdbench.runner import finished_record, job_id, reusable_record

        assert self.config is not None and self.hydra_context is not None
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:
            os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))

        returns: list[JobReturn | None] = [None] * len(job_overrides)
        pending = []  # (position in the batch, overrides, job id, start of its earlier record)
        for pos, overrides in enumerate(job_overrides):
            sweep_cfg = self.hydra_context.config_loader.load_sweep_config(
                self.config, list(overrides))
            job_cfg = _job_cfg_from_root(sweep_cfg)
            jid = job_id(job_cfg)
            record = reusable_record(job_cfg, sweep_dir / jid)
            if record is not None:
                # counted and shown as the job itself would on a rerun: "ok, reused"
                line = progress_line(record, sweep_dir, 0.0)
                if os.environ.get(progress.LIVE_ENV) != "1":
                    print(line, flush=True)
                returns[pos] = JobReturn(overrides=list(overrides), cfg=sweep_cfg,
                                         working_dir=str(sweep_dir / jid),
                                         status=JobStatus.COMPLETED, _return_value="reused")
            else:
                earlier = finished_record(sweep_dir / jid)  # a failed or cancelled one, redone
                pending.append((pos, list(overrides), jid, (earlier or {}).get("started")))
        reused = len(job_overrides) - len(pending)
        print(f"lfdbench: {len(pending)} job(s) submitted to SLURM"
              + (f", {reused} reused from their records (not submitted)" if reused else ""),
              flush=True)
        if pending:
            jobs = self._submit([(initial_job_idx + pos, ov) for pos, ov, _, _ in pending])
            for (pos, overrides, jid, earlier_start), job in zip(pending, jobs):
                returns[pos] = self._collect(job, overrides, jid, sweep_dir, earlier_start)
        return returns

    def _submit(self, numbered: list[tuple[int, list[str]]]):
        """One SLURM job array for these ``(job number, overrides)``."""
        import submitit

        executor = submitit.AutoExecutor(
            cluster=self._EXECUTOR, folder=self.params["submitit_folder"],
            **{f"{self._EXECUTOR}_max_num_timeout": self.params["max_num_timeout"]}
            if "max_num_timeout" in self.params else {})
        generic = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(**{
            key if key in generic else f"{self._EXECUTOR}_{key}": value
            for key, value in self.params.items() if key not in _EXECUTOR_KEYS})
        for num, overrides in numbered:
            log.info(f"\t#{num} : {' '.join(filter_overrides(overrides))}")
        state = Singleton.get_state()
        return executor.map_array(
            self, [ov for _, ov in numbered], ["hydra.sweep.dir"] * len(numbered),
            [num for num, _ in numbered], [f"job_id_for_{num}" for num, _ in numbered],
            [state] * len(numbered))

    @staticmethod
    def _collect(job: Any, overrides: list[str], jid: str, sweep_dir: Path,
                 earlier_start: str | None) -> JobReturn:
        """The job's return, or, if it ended without one, a note to the end-of-sweep callback.

        ``earlier_start``: the start time of the (not reusable) record the job's folder held
        when it was submitted, so that only a record this job wrote counts as its result.
        """
        from submitit.core.utils import UncompletedJobError

        from lfdbench.hydra_callbacks import note_unfinished
        from lfdbench.runner import finished_record
        from lfdbench.slurm import NOT_FOUND

        try:
            return job.results()[0]
        except UncompletedJobError as exc:
            state = getattr(job, "state", "UNKNOWN")
            record = finished_record(sweep_dir / jid)
            if record is not None and record.get("started") != earlier_start:
                # the job wrote its record (e.g. `timeout`) and was killed before submitit
                # wrote its own result: the record is the result
                return JobReturn(overrides=overrides, working_dir=str(sweep_dir / jid),
                                 status=JobStatus.COMPLETED, _return_value=record["status"])
            if state == NOT_FOUND:
                state = "(unknown to SLURM: cancelled before it started, or long finished)"
            why = f"SLURM job {job.job_id} ended {state} without a result"
            detail = str(exc).strip().splitlines()
            print(f"lfdbench: error: job {jid}: {why}"
                  + (f" ({detail[0][:200]})" if detail else "")
                  + "; no record, the next run redoes it", flush=True)
            note_unfinished(jid, why)
            return JobReturn(overrides=overrides, working_dir=str(sweep_dir / jid),
                             status=JobStatus.COMPLETED, _return_value="unfinished")
