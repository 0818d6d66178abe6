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


def _register_launchers():
    """Hydra finds launchers by walking the ``hydra_plugins`` namespace, which misses the part
    of it an editable install provides; lfdbench's own are registered by name instead."""
    from hydra.core.plugins import Plugins
    from hydra_plugins.lfdbench_launcher.slurm_launcher import SlurmLauncher
    from hydra_plugins.lfdbench_launcher.sweeper import CheckedSweeper

    Plugins.instance().register(SlurmLauncher)
    Plugins.instance().register(CheckedSweeper)


_register_launchers()

EXCLUDED_FROM_JOB = ("hydra",)


def _job_cfg_from_root(root) -> dict:
    # Drop the hydra node before resolving: hydra.run.dir itself calls lfd_job_id.
    keys = [k for k in root.keys() if k not in EXCLUDED_FROM_JOB]
    return OmegaConf.to_container(OmegaConf.masked_copy(root, keys), resolve=True)


def _job_id_resolver(*, _root_):
    return runner.job_id(_job_cfg_from_root(_root_))


def _output_dir_resolver(*, _root_):
    # ${output_root}/${name}, checked before Hydra makes a folder or writes a file
    root = OmegaConf.select(_root_, "output_root")
    name = OmegaConf.select(_root_, "name")
    runner.check_execution_keys({k: OmegaConf.select(_root_, k) for k in runner.EXECUTION_KEYS})
    return f"{root}/{name}"


if not OmegaConf.has_resolver("lfd_job_id"):
    OmegaConf.register_new_resolver("lfd_job_id", _job_id_resolver)
if not OmegaConf.has_resolver("lfd_output_dir"):
    OmegaConf.register_new_resolver("lfd_output_dir", _output_dir_resolver)


def _default_name_resolver(*, _root_):
    """``name`` when the command gives none: a single run gets a folder of its own,
    ``<method>__<task id>``; a sweep the experiment's name, else ``sweep``."""
    mode = OmegaConf.select(_root_, "hydra.mode", default=None)
    if str(mode) in ("MULTIRUN", "RunMode.MULTIRUN"):
        choice = OmegaConf.select(_root_, "hydra.runtime.choices.experiment", default=None)
        return str(choice).replace("/", "_") if choice else "sweep"
    keys = [k for k in _root_.keys() if k not in EXCLUDED_FROM_JOB + ("name",)]
    try:
        cfg = OmegaConf.to_container(OmegaConf.masked_copy(_root_, keys), resolve=True)
        spec = runner.JobSpec.from_config(cfg)
        return spec.id.rsplit("__", 1)[0]
    except Exception:
        return "single"


if not OmegaConf.has_resolver("lfd_default_name"):
    OmegaConf.register_new_resolver("lfd_default_name", _default_name_resolver)


def job_label(rec: dict) -> str:
    task = rec["task"].get("id") or rec["task"].get("name")
    return f"{rec['method']['name']} on {task}"


def progress_line(rec: dict, sweep_dir: Path | None, seconds: float) -> str:
    """The line a finished job prints (``[k of N]`` in a sweep); records it in the sweep."""
    from . import progress

    entry = {"job": rec["job_id"], "label": job_label(rec), "status": rec["status"],
             "kind": rec.get("failure_kind"), "reused": bool(rec.get("_reused")),
             "seconds": round(seconds, 2), "error": str(rec.get("error") or "")[:500]}
    if sweep_dir is None:
        return progress.finished_line(entry, None, 0).split("] ", 1)[1]
    done = progress.append_finished(sweep_dir, entry)
    return progress.finished_line(entry, _sweep_total(sweep_dir), done)


def _sweep_total(sweep_dir: Path) -> int | None:
    import json

    try:
        n = json.loads((sweep_dir / ".lfdbench_sweep.json").read_text())["n_jobs"]
        return int(n) if n is not None else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


@hydra.main(version_base="1.3", config_path="pkg://lfdbench.conf", config_name="config")
def hydra_app(cfg: DictConfig):
    import os

    from . import progress

    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    os.environ[LAUNCHER_ENV] = str(hc.runtime.choices.get("hydra/launcher") or "basic")
    job_cfg = _job_cfg_from_root(cfg)
    job_dir = Path(hc.runtime.output_dir)
    sweep_dir = job_dir.parent if multirun else None
    live = multirun and os.environ.get(progress.LIVE_ENV) == "1"
    interactive = (not multirun) and sys.stderr.isatty() and job_cfg.get("progress", True)
    spec = runner.JobSpec.from_config(job_cfg)
    label = f"{spec.method_name} on {spec.task_id or spec.task_name}"
    status = progress.status_file(sweep_dir, spec.id) if multirun else None
    state = {"stage": "starting", "started": time.time(), "notes": []}

    def on_stage(stage: str):
        # runs in the job's forked child: the parent (or the sweep's monitor) reads it
        state["stage"] = stage
        try:
            if multirun:
                progress.write_status(status, job=spec.id, label=label, **state)
            elif interactive:
                print(f"\r... {stage[:60]:<60}", end="", file=sys.stderr, flush=True)
        except Exception:  # progress never fails a job
            pass

    def on_note(text: str):
        if live:
            state["notes"] = state["notes"] + [text]
            progress.write_status(status, job=spec.id, label=label, **state)
        else:
            if interactive:
                print("\r" + " " * 64 + "\r", end="", file=sys.stderr)
            print(text, file=sys.stderr, flush=True)

    t0 = time.time()
    if multirun:
        on_stage("starting")
    progress.set_reporter(on_stage, on_note)
    try:
        rec = runner.run_job(job_cfg, job_dir, on_stage=on_stage)
    except runner.OutputError as exc:
        if not multirun:
            raise  # one line and exit code 6 (lfdbench.cli)
        # not a failure of the job: no record; the sweep goes on and exits 6 (hydra_callbacks)
        print(f"lfdbench: error: {exc} (job not recorded; it is redone by a rerun)",
              file=sys.stderr, flush=True)
        return "unrecorded"
    finally:
        progress.set_reporter(None, None)
        if status is not None:
            progress.clear_status(status)
    if interactive:
        print("\r" + " " * 64 + "\r", end="", file=sys.stderr, flush=True)
    line = progress_line(rec, sweep_dir, time.time() - t0)
    if not live:  # a live display prints the finished jobs itself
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
