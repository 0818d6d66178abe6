"""The Hydra application behind ``lfdbench`` (runs and sweeps).

Output paths live in one place, ``conf/config.yaml``: a single run works in
``${output_root}/${name}/<job id>``, a sweep in ``${output_root}/${name}`` with
one sub-folder per job, named by :func:`lfdbench.runner.job_id` through the
``lfd_job_id`` resolver, so a reordered grid maps every job to the same folder.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from . import runner
from .configs import register_plugin_configs
from .slurm import LAUNCHER_ENV

register_plugin_configs()  # method/<name> and task/<name>, from the plugins' constructors

EXCLUDED_FROM_JOB = ("hydra",)


def _job_cfg_from_root(root) -> dict:
    # Drop the hydra node before resolving: hydra.run.dir itself calls lfd_job_id.
    keys = [k for k in root.keys() if k not in EXCLUDED_FROM_JOB]
    return OmegaConf.to_container(OmegaConf.masked_copy(root, keys), resolve=True)


def _job_id_resolver(*, _root_):
    return runner.job_id(_job_cfg_from_root(_root_))


if not OmegaConf.has_resolver("lfd_job_id"):
    OmegaConf.register_new_resolver("lfd_job_id", _job_id_resolver)


def progress_line(rec: dict, sweep_dir: Path | None, seconds: float) -> str:
    status = rec["status"] + (f" ({rec['failure_kind']})" if rec["status"] != "ok" else "")
    if rec.get("_reused"):
        status += ", reused"
    prefix = ""
    if sweep_dir is not None:
        total = _sweep_total(sweep_dir)
        done = _count_finished(sweep_dir, rec["job_id"])
        prefix = f"[{done} of {total}] " if total else f"[{done}] "
    task = rec["task"].get("id") or rec["task"].get("name")
    return f"{prefix}{rec['method']['name']} on {task}: {status}, {seconds:.1f} s"


PROGRESS_FILE = ".lfdbench_progress"


def _count_finished(sweep_dir: Path, job: str) -> int:
    """Append this job to the sweep's progress file and count the jobs finished so far.

    One short ``O_APPEND`` write per job is atomic, so parallel workers do not
    lose lines; the sweep's start empties the file (see hydra_callbacks).
    """
    import os

    path = sweep_dir / PROGRESS_FILE
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, (job + "\n").encode())
        finally:
            os.close(fd)
        return len(set(path.read_text().split()))
    except OSError:
        return sum(1 for _ in sweep_dir.glob("*/run.json"))


def _sweep_total(sweep_dir: Path) -> int | None:
    import json

    try:
        n = json.loads((sweep_dir / ".lfdbench_sweep.json").read_text())["n_jobs"]
        return int(n) if n is not None else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


@hydra.main(version_base="1.3", config_path="pkg://lfdbench.conf", config_name="config")
def hydra_app(cfg: DictConfig):
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    os.environ[LAUNCHER_ENV] = str(hc.runtime.choices.get("hydra/launcher") or "basic")
    job_cfg = _job_cfg_from_root(cfg)
    job_dir = Path(hc.runtime.output_dir)
    interactive = (not multirun) and sys.stderr.isatty() and job_cfg.get("progress", True)

    def on_stage(stage: str):
        if interactive:
            print(f"\r... {stage:<30}", end="", file=sys.stderr, flush=True)

    t0 = time.time()
    rec = runner.run_job(job_cfg, job_dir, on_stage=on_stage)
    if interactive:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr, flush=True)
    line = progress_line(rec, job_dir.parent if multirun else None, time.time() - t0)
    print(line, flush=True)
    if rec["status"] == "failed":
        print(f"  reason: {rec.get('error')}", flush=True)
    if not multirun:
        from .report import format_single_run

        print(format_single_run(rec, job_dir))
        if rec["status"] == "failed":
            # a failed single run is a failed command; a sweep goes on (see the callback)
            raise SystemExit(rec["exit_code"])
    return rec["status"]
