"""Run one job: build the task and the method, fit, evaluate, write records.

A job works in its own folder and writes, atomically, ``model.pkl`` (one per
fit set: ``model.pkl`` for a single set, ``model-<set>.pkl`` otherwise),
``rollouts.npz`` and, last, ``run.json``, which marks the job complete. A job
that raises, diverges, returns a non-finite model or exceeds its time limit is
recorded as failed with its reason; it never raises into the sweep.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import random
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

import numpy as np

from . import registry
from .errors import ConfigError, FitFailed, LfdBenchError
from .integrate import IntegratorSettings
from .records import (RUN_SCHEMA, CorruptRecordError, atomic_write_json, atomic_write_npz,
                      environment_info, now_iso, read_run_record, to_jsonable)

#: config keys that steer execution but do not change a job's result
EXECUTION_KEYS = ("force", "retry_failed", "timeout_s", "name", "output_root", "figures",
                  "save_rollouts", "progress")
IDENTITY_KEYS = ("method", "task", "seed", "integrator")


def job_identity(job_cfg: dict) -> dict:
    """The part of a job's config that determines its result."""
    return {k: job_cfg.get(k) for k in IDENTITY_KEYS}


def job_hash(job_cfg: dict) -> str:
    blob = json.dumps(to_jsonable(job_identity(job_cfg)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:10]


def job_id(job_cfg: dict) -> str:
    """Deterministic folder name: ``<method>__<task id>__<hash of the identity>``.

    The same settings give the same id whatever the order of a sweep's grid.
    """
    method = str((job_cfg.get("method") or {}).get("name", "unknown"))
    task_id = _task_id(job_cfg)
    # an invalid task still gets a folder, where its failure is recorded
    task_slug = task_id.replace("/", "_") if task_id else \
        str((job_cfg.get("task") or {}).get("name", "unknown"))
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in f"{method}__{task_slug}")
    return f"{safe}__{job_hash(job_cfg)}"


def _task_id(job_cfg: dict) -> str | None:
    """The task's versioned id (``lasa/Angle-v2``), or None if the task config is invalid."""
    task_cfg = dict(job_cfg.get("task") or {})
    try:
        return registry.make("task", task_cfg.pop("name"), task_cfg).task_id
    except Exception:
        return None


def split_plugin_cfg(node: dict | None, kind: str) -> tuple[str, dict]:
    node = dict(node or {})
    if "name" not in node:
        raise ConfigError(f"{kind} config has no 'name' (choose one with {kind}=NAME)")
    name = node.pop("name")
    if not isinstance(name, str):
        raise ConfigError(f"{kind}.name must be a string, got {name!r}")
    return name, node


def finished_record(job_dir: Path) -> dict | None:
    """The complete record in ``job_dir``, or None if absent or corrupt."""
    try:
        return read_run_record(Path(job_dir) / "run.json")
    except (FileNotFoundError, CorruptRecordError):
        return None


def check_execution_keys(job_cfg: dict):
    """Reject a malformed execution setting before any job starts or record is touched.

    These settings belong to the command, not to a job's result, so a bad one
    raises :class:`ConfigError` (exit code 2) instead of being recorded as a failed job.
    """
    timeout = job_cfg.get("timeout_s")
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                or not 0 <= timeout < float("inf")):
        raise ConfigError(f"timeout_s must be a number of seconds >= 0 (0: no limit), "
                          f"got {timeout!r}")
    for key in ("force", "retry_failed", "figures", "save_rollouts"):
        value = job_cfg.get(key)
        if value is not None and not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")


def run_job(job_cfg: dict, job_dir, *, on_stage: Callable[[str], None] | None = None) -> dict:
    """Run (or reuse) one job and return its run record.

    Parameters
    ----------
    job_cfg : dict
        Resolved config: ``method``, ``task``, ``seed``, ``integrator``,
        ``timeout_s``, ``force``, ``retry_failed``, ...
    job_dir : path
        The job's folder (created if needed).

    Raises
    ------
    ConfigError
        For a malformed execution setting (``timeout_s``, ``force``, ...);
        everything that goes wrong in the job itself is recorded instead.
    """
    job_dir = Path(job_dir)
    check_execution_keys(job_cfg)
    existing = finished_record(job_dir)
    if existing is not None and not job_cfg.get("force", False):
        rerun_failed = job_cfg.get("retry_failed", False) and existing["status"] == "failed"
        if existing.get("job_hash") == job_hash(job_cfg) and not rerun_failed:
            existing["_reused"] = True
            return existing
    job_dir.mkdir(parents=True, exist_ok=True)
    (job_dir / "run.json").unlink(missing_ok=True)  # a stale or corrupt record is redone
    for stale in job_dir.glob(".*.tmp"):  # left by a job killed while writing
        stale.unlink(missing_ok=True)

    timeout = float(job_cfg.get("timeout_s") or 0)
    started = time.time()
    if timeout <= 0:
        return execute_job(job_cfg, job_dir, on_stage=on_stage)

    ctx = mp.get_context("fork")
    proc = ctx.Process(target=_child, args=(job_cfg, str(job_dir), os.getpid()), daemon=False)
    proc.start()
    proc.join(timeout)
    if proc.is_alive():
        _kill(proc)
        return _write_failure(job_cfg, job_dir, "timeout",
                              f"job exceeded its time limit of {timeout:g} s and was stopped",
                              started)
    record = finished_record(job_dir)
    if record is None:
        code = proc.exitcode
        why = (f"worker process died with signal {-code}" if code is not None and code < 0
               else f"worker process exited with code {code} without a record")
        return _write_failure(job_cfg, job_dir, "crashed", why, started)
    return record


def _child(job_cfg: dict, job_dir: str, parent_pid: int):
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    _die_with_parent(parent_pid)
    try:
        execute_job(job_cfg, Path(job_dir))
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


def _die_with_parent(parent_pid: int):
    """Make this job process end if the process that waits for it is killed.

    Otherwise a job orphaned by a killed sweep or launcher worker would go on and
    write its record later, while a rerun does the same job again (Linux only).
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _kill(proc):
    proc.kill()
    proc.join(5)


def _base_record(job_cfg: dict) -> dict:
    return {
        "schema": RUN_SCHEMA,
        "job_id": job_id(job_cfg),
        "job_hash": job_hash(job_cfg),
        "status": None,
        "failure_kind": None,
        "error": None,
        "config": job_cfg,
        "seed": job_cfg.get("seed"),
        "method": {"name": (job_cfg.get("method") or {}).get("name"),
                   "params": {k: v for k, v in (job_cfg.get("method") or {}).items() if k != "name"}},
        # the id also in records the parent writes for a timed-out or crashed job, so the
        # report puts them in their task's table
        "task": {"name": (job_cfg.get("task") or {}).get("name"), "id": _task_id(job_cfg),
                 "params": {k: v for k, v in (job_cfg.get("task") or {}).items() if k != "name"}},
        "metrics": {},
        "metric_notes": {},
        "timings": {},
        "environment": environment_info(),
        "started": now_iso(),
    }


def _write_failure(job_cfg, job_dir, kind, message, started) -> dict:
    rec = _base_record(job_cfg)
    rec.update(status="failed", failure_kind=kind, error=message,
               timings={"total_s": time.time() - started}, finished=now_iso(), complete=True)
    atomic_write_json(Path(job_dir) / "run.json", rec)
    return read_run_record(Path(job_dir) / "run.json")


def _seed_everything(seed: int):
    random.seed(seed)
    np.random.seed(seed % 2**32)


def execute_job(job_cfg: dict, job_dir: Path, *, on_stage=None) -> dict:
    """Run the job in this process and write its records (never raises LfdBenchError).

    BLAS and OpenMP run single-threaded inside a job: its matrices are tiny, and
    with parallel sweep workers on few cores threaded BLAS only adds contention.
    """
    from .threads import single_threaded

    with single_threaded():
        return _execute_job(job_cfg, job_dir, on_stage=on_stage)


def _execute_job(job_cfg: dict, job_dir: Path, *, on_stage=None) -> dict:
    stage = on_stage or (lambda s: None)
    t_start = time.time()
    rec = _base_record(job_cfg)
    seed = job_cfg.get("seed", 0)
    try:
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(f"seed must be an integer, got {seed!r}")
        _seed_everything(seed)
        integrator = IntegratorSettings(**dict(job_cfg.get("integrator") or {}))
        rec["integrator"] = integrator.as_dict()
        method_name, method_params = split_plugin_cfg(job_cfg.get("method"), "method")
        task_name, task_params = split_plugin_cfg(job_cfg.get("task"), "task")
        task = registry.make("task", task_name, task_params)
        rec["task"]["id"] = task.task_id
        method_cls = registry.get_class("method", method_name)
        method_params = _fill_seed(method_cls, method_params, seed)
        method = registry.make("method", method_name, method_params)
        rec["method"].update(params=method.get_params(), version=method_cls.version,
                             reference=getattr(method_cls, "reference", ""),
                             source=registry.plugin_info("method", method_name).source,
                             time_indexed=bool(method_cls.time_indexed))
        stage("loading task")
        task.load()
        rec["task"].update(id=task.task_id, version=task.version, n_dims=task.n_dims,
                           fingerprint=task.fingerprint(), protocol=task.protocol(),
                           source=registry.plugin_info("task", task_name).source)
        skip, reason = method.skip(task)
        if skip:
            rec.update(status="skipped", failure_kind="skipped", error=str(reason or "skipped"))
            return _finish(rec, job_dir, t_start)

        models, fit_s, fit_info = {}, {}, {}
        for set_name, demos in task.fit_sets().items():
            stage(f"fitting {set_name}")
            model = method.clone()
            t0 = time.perf_counter()
            try:
                model.fit(demos)
            finally:
                fit_s[set_name] = time.perf_counter() - t0
                fit_info[set_name] = _safe_fit_info(model)
                rec["timings"]["fit_s"] = fit_s
                rec["method"]["fit_info"] = fit_info
            _check_finite_model(model, demos, set_name)
            models[set_name] = model
        rec["method"]["choices"] = method.choices() if not models else \
            next(iter(models.values())).choices()
        rec["certificate"] = _certificate_summary(fit_info)

        stage("evaluating")
        t0 = time.perf_counter()
        result = task.evaluate(models, integrator=integrator, seed=seed)
        rec["timings"]["evaluate_s"] = time.perf_counter() - t0
        metrics = dict(result.metrics)
        if "TrainingTime" in task.metric_names:
            metrics["TrainingTime"] = float(sum(fit_s.values()))
        rec["metrics"] = {k: metrics.get(k) for k in task.metric_names} | {
            k: v for k, v in metrics.items() if k not in task.metric_names}
        rec["metric_notes"] = result.notes
        rec["details"] = result.details

        for set_name, model in models.items():
            fname = "model.pkl" if len(models) == 1 else f"model-{set_name}.pkl"
            model.save(job_dir / fname)
        if job_cfg.get("save_rollouts", True) and result.arrays:
            atomic_write_npz(job_dir / "rollouts.npz", result.arrays)
        if job_cfg.get("figures", True):
            stage("figures")
            try:
                rec["figures"] = [str(p.relative_to(job_dir)) for p in
                                  task.write_figures(models, result, job_dir)]
            except Exception as exc:  # a figure never fails a job; say why it is missing
                rec["figures_error"] = f"{type(exc).__name__}: {exc}"
        rec["status"] = "ok"
    except FitFailed as exc:
        rec.update(status="failed", failure_kind=f"fit_failed:{exc.status}", error=exc.message)
        rec["method"].setdefault("fit_info", {})["failure"] = to_jsonable(exc.info)
    except LfdBenchError as exc:
        kind = "invalid_config" if isinstance(exc, ConfigError) else type(exc).__name__
        rec.update(status="failed", failure_kind=kind, error=str(exc))
    except MemoryError:
        rec.update(status="failed", failure_kind="MemoryError", error="out of memory")
    except Exception as exc:
        rec.update(status="failed", failure_kind="exception",
                   error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    return _finish(rec, job_dir, t_start)


def _finish(rec: dict, job_dir: Path, t_start: float) -> dict:
    rec["timings"]["total_s"] = time.time() - t_start
    rec["finished"] = now_iso()
    rec["complete"] = True
    atomic_write_json(Path(job_dir) / "run.json", rec)
    return read_run_record(Path(job_dir) / "run.json")


def _fill_seed(method_cls, params: dict, seed: int) -> dict:
    """Give a method's ``random_state``/``seed`` parameter the job seed when unset."""
    params = dict(params)
    for key in ("random_state", "seed"):
        if key in method_cls._param_names() and params.get(key) is None:
            params[key] = seed
    return params


def _safe_fit_info(model) -> dict:
    try:
        return to_jsonable(model.fit_info())
    except Exception as exc:
        return {"error": f"fit_info() raised {type(exc).__name__}: {exc}"}


def _certificate_summary(fit_info: dict) -> dict | None:
    """Per fit set: whether the method's certificate verified (None if it has none)."""
    out = {}
    for set_name, info in fit_info.items():
        cert = info.get("certificate") if isinstance(info, dict) else None
        out[set_name] = None if not isinstance(cert, dict) else cert.get("verified")
    return out if any(v is not None for v in out.values()) else None


def _check_finite_model(model, demos, set_name: str):
    """Catch a NaN/inf model before any metric is computed."""
    from .errors import FitFailed as _FitFailed

    if model.time_indexed:
        d = demos[0]
        (traj,) = model.rollout(d.x[:1], d.t - d.t[0])
        ok = np.all(np.isfinite(traj.x)) and np.all(np.isfinite(traj.xdot))
    else:
        X = np.vstack([d.x[:: max(1, d.n_steps // 100)] for d in demos])
        with np.errstate(all="ignore"):
            V = np.asarray(model.predict(X), float)
        ok = V.shape == X.shape and np.all(np.isfinite(V))
    if not ok:
        raise _FitFailed("nonfinite_model",
                         f"the fitted model for {set_name!r} gives NaN or inf velocities at the "
                         "training states; metrics were not computed")
