"""The Python API: the same jobs, folders and records as the ``lfdbench`` command.

>>> import lfdbench.api as lb
>>> rec = lb.run(method="vfp", task="lasa", task_params={"shape": "Angle"}, out="outputs/api")
>>> df = lb.sweep({"method": ["vfp", "dmp"], "task.shape": ["Angle", "GShape"]}, out="outputs/grid")
>>> record, models, rollouts = lb.load_run(rec["path"])

Every job's config is composed by Hydra from ``conf/config.yaml`` and the
plugins' generated configs exactly as for the command line (so a job run here
and the same job run by ``lfdbench`` share a folder and reuse each other's
records), checked before anything runs (:mod:`lfdbench.validate`) and run by
:func:`lfdbench.runner.run_job` in a forked process with its time limit.
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["run", "sweep", "load_run", "records", "report", "job_config"]


def _compose(method: str, task: str) -> dict:
    """The default config of one job with this method and task, as the CLI composes it."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from . import app  # noqa: F401  registers the plugin configs and the resolvers

    was = GlobalHydra.instance().is_initialized()
    if was:
        GlobalHydra.instance().clear()
    try:
        with initialize_config_module("lfdbench.conf", version_base="1.3"):
            cfg = compose("config", overrides=[f"method={method}", f"task={task}"])
    finally:
        if GlobalHydra.instance().is_initialized():
            GlobalHydra.instance().clear()
    cfg = OmegaConf.to_container(cfg, resolve=False)
    cfg.pop("hydra", None)
    cfg.pop("name", None)  # set by the caller (the default is a resolver for the CLI)
    return cfg


def _unknown_group(kind: str, name: Any):
    from . import registry
    from .validate import InvalidJobsError

    names = registry.available(kind)
    if not isinstance(name, str) or name not in names:
        raise InvalidJobsError([f"unknown {kind} {name!r}{registry.did_you_mean(name, names)} "
                                f"(registered: {', '.join(names)})"], 1)


def job_config(method: str | dict | None = None, task: str | dict | None = None, *,
               method_params: dict | None = None, task_params: dict | None = None,
               **settings) -> dict:
    """One job's full config: the defaults with ``method``/``task`` chosen and the rest set.

    ``method`` and ``task`` are a name or a dict with ``name`` and parameters (default:
    the choices of ``conf/config.yaml``, as for the command);
    ``settings`` are top-level keys (``seed``, ``timeout_s``, ``figures``,
    ``integrator={...}``) or dotted ones given as a dict (``**{"task.shape": "GShape"}``).
    """
    from .validate import _default_choice

    method = _default_choice("method") if method is None else method
    task = _default_choice("task") if task is None else task
    m = dict(method) if isinstance(method, dict) else {"name": method}
    t = dict(task) if isinstance(task, dict) else {"name": task}
    _unknown_group("method", m.get("name"))
    _unknown_group("task", t.get("name"))
    cfg = _compose(m.pop("name"), t.pop("name"))
    cfg["method"].update(m, **(method_params or {}))
    cfg["task"].update(t, **(task_params or {}))
    for key, value in settings.items():
        head, _, rest = key.partition(".")
        if rest:
            node = cfg.setdefault(head, {})
            for part in rest.split(".")[:-1]:
                node = node.setdefault(part, {})
            node[rest.split(".")[-1]] = value
        elif isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    return cfg


def _folder(out, name: str | None, default: str) -> Path:
    return Path(out) if out is not None else Path("outputs") / (name or default)


def run(method: str | dict | None = None, task: str | dict | None = None, *, out=None,
        method_params: dict | None = None, task_params: dict | None = None, **settings) -> dict:
    """Run (or reuse) one job and return its run record (``record["path"]``: its folder).

    The job's folder is ``out/<job id>`` (``out`` defaults to
    ``outputs/<method>__<task id>``, as ``lfdbench`` names a single run's folder).
    A job that fails is recorded and returned with ``status == "failed"``; a
    misconfigured one raises :class:`lfdbench.ConfigError` before anything is written.
    """
    from .runner import JobSpec, run_job
    from .validate import check_jobs

    cfg = job_config(method, task, method_params=method_params, task_params=task_params,
                     **settings)
    check_jobs([cfg])
    spec = JobSpec.from_config(cfg)
    folder = _folder(out, settings.get("name"), spec.id.rsplit("__", 1)[0])
    cfg["name"], cfg["output_root"] = folder.name, str(folder.parent)
    rec = run_job(cfg, folder / spec.id)
    rec["path"] = str(folder / spec.id)
    return rec


def _grid(grid) -> list[dict]:
    """A dict of lists (cartesian product, in order) or a list of dicts, as a list of dicts."""
    if isinstance(grid, dict):
        keys = list(grid)
        values = [v if isinstance(v, (list, tuple)) else [v] for v in grid.values()]
        return [dict(zip(keys, combo)) for combo in itertools.product(*values)]
    return [dict(g) for g in grid]


def _one(cfg: dict, job_dir: str) -> dict:
    from .runner import run_job

    return run_job(cfg, job_dir)


def sweep(grid: dict | Iterable[dict], *, out=None, name: str | None = None, n_jobs: int = 1,
          report: bool = True, **settings) -> pd.DataFrame:
    """Run every job of ``grid`` into one folder and return their records as a DataFrame.

    ``grid`` maps keys to lists of values, e.g. ``{"method": ["vfp", "cvfp"],
    "method.degree": [3, 5], "task.shape": ["Angle", "GShape"]}`` (every
    combination), or is a list of such dicts with single values (exactly those
    jobs). ``settings`` apply to every job. Every job is checked before any runs.
    ``n_jobs > 1`` runs them in that many joblib workers. Finished jobs are
    reused as by the CLI; with ``report`` the tables and ``index.html`` are
    written at the end. The folder is ``out`` (default ``outputs/<name or "sweep">``).
    """
    from .hydra_callbacks import MANIFEST
    from .records import atomic_write_json, machine_summary, now_iso
    from .report import runs_table
    from .runner import JobSpec
    from .validate import InvalidJobsError, job_problems

    folder = _folder(out, name, "sweep")
    cfgs, problems = [], []
    for point in _grid(grid):
        point = {**settings, **point}
        method, task = point.pop("method", None), point.pop("task", None)
        try:
            cfg = job_config(method, task, **point)
        except InvalidJobsError as exc:
            problems += exc.problems
            continue
        cfg["name"], cfg["output_root"] = folder.name, str(folder.parent)
        problems += job_problems(cfg)
        cfgs.append(cfg)
    if problems:
        raise InvalidJobsError(problems, len(cfgs))
    started = time.time()
    manifest = {"n_jobs": len(cfgs), "command": f"lfdbench.api.sweep({_short(grid)})",
                "started": now_iso()}
    atomic_write_json(folder / MANIFEST, manifest)
    dirs = [str(folder / JobSpec.from_config(c).id) for c in cfgs]
    if n_jobs and n_jobs > 1:
        from joblib import Parallel, delayed

        recs = Parallel(n_jobs=n_jobs, backend="loky")(
            delayed(_one)(c, d) for c, d in zip(cfgs, dirs))
    else:
        recs = [_one(c, d) for c, d in zip(cfgs, dirs)]
    manifest.update(finished=now_iso(), wall_s=round(time.time() - started, 1),
                    workers=n_jobs or 1, machine=machine_summary())
    atomic_write_json(folder / MANIFEST, manifest)
    for rec, d in zip(recs, dirs):
        rec["_path"] = d
    if report:
        globals()["report"](folder)
    df = runs_table(recs)
    df["path"] = dirs
    return df


def _short(grid) -> str:
    text = json.dumps(grid, default=str)
    return text if len(text) < 300 else text[:297] + "..."


def load_run(path) -> tuple[dict, dict, dict]:
    """``(record, models, rollouts)`` of a job folder (or its ``run.json``).

    ``models`` maps each fit set to its loaded model (``{}`` for a failed run),
    ``rollouts`` each array of ``rollouts.npz`` (``{}`` if none was saved).
    """
    import numpy as np

    from .method import load_model
    from .records import read_run_record

    folder = Path(path)
    if folder.name == "run.json":
        folder = folder.parent
    rec = read_run_record(folder / "run.json")
    models = {}
    for pkl in sorted(folder.glob("model*.pkl")):
        key = pkl.stem.split("-", 1)[1] if "-" in pkl.stem else \
            next(iter((rec.get("timings") or {}).get("fit_s") or {"model": 0}))
        models[key] = load_model(pkl)
    rollouts = {}
    if (folder / "rollouts.npz").is_file():
        with np.load(folder / "rollouts.npz", allow_pickle=False) as data:
            rollouts = {k: data[k] for k in data.files}
    return rec, models, rollouts


def records(folder) -> pd.DataFrame:
    """One row per run record under ``folder`` (the ``runs.csv`` columns, plus ``path``)."""
    from .report import collect_records, runs_table

    recs, _ = collect_records(folder)
    df = runs_table(recs)
    if len(df):
        df["path"] = [r["_path"] for r in recs]
    return df


def report(folder, out=None) -> list[Path]:
    """Write the tables and ``index.html`` for the runs under ``folder``; return the paths."""
    from .report import write_report

    return write_report(Path(folder), out_dir=Path(out) if out else None, html=True)
