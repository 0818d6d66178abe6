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
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import registry, slurm
from .errors import ConfigError, FitFailed, InvalidDemonstrationError, LfdBenchError, OutputError
from .integrate import IntegratorSettings
from .records import (RUN_SCHEMA, CorruptRecordError, atomic_write_json, atomic_write_npz,
                      environment_info, now_iso, read_run_record, to_jsonable)

#: config keys that steer execution but do not change a job's result
EXECUTION_KEYS = ("force", "retry_failed", "timeout_s", "name", "output_root", "figures",
                  "save_rollouts", "progress")
IDENTITY_KEYS = ("method", "task", "seed", "integrator")


def split_plugin_cfg(node: dict | None, kind: str) -> tuple[str, dict]:
    node = dict(node or {})
    if "name" not in node:
        raise ConfigError(f"{kind} config has no 'name' (choose one with {kind}=NAME)")
    name = node.pop("name")
    if not isinstance(name, str):
        raise ConfigError(f"{kind}.name must be a string, got {name!r}")
    return name, node


def _with_defaults(kind: str, node) -> dict:
    """A plugin's config node with every constructor default filled in.

    Configs generated from the signature already hold them all; a partial dict
    from the Python API gets the same identity (and folder) as the full one.
    """
    node = dict(node or {})
    try:
        cls = registry.get_class(kind, node.get("name"))
    except (LfdBenchError, TypeError):
        return node  # an unknown plugin: its failure is recorded by the job
    from .configs import yaml_value

    return {"name": node["name"], **{k: yaml_value(v, kind) for k, v in cls.default_params().items()
                                     if k not in node}, **{k: v for k, v in node.items() if k != "name"}}


@dataclass(frozen=True)
class JobSpec:
    """One job, described once: its config, identity, hash, task id and folder name.

    Build it with :meth:`from_config`; ``task_id`` is None when the task config is
    invalid (the job still gets a folder, where its failure is recorded).
    """

    cfg: dict
    hash: str
    task_id: str | None
    id: str

    @classmethod
    def from_config(cls, job_cfg: dict) -> "JobSpec":
        cfg = dict(job_cfg)
        for kind in ("method", "task"):
            if isinstance(cfg.get(kind), dict):
                cfg[kind] = _with_defaults(kind, cfg[kind])
        identity = {k: cfg.get(k) for k in IDENTITY_KEYS}
        blob = json.dumps(to_jsonable(identity), sort_keys=True, separators=(",", ":"))
        digest = hashlib.sha256(blob.encode()).hexdigest()[:10]
        task_id = _task_id(cfg)
        method = str((cfg.get("method") or {}).get("name", "unknown"))
        task_slug = task_id.replace("/", "_") if task_id else \
            str((cfg.get("task") or {}).get("name", "unknown"))
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in f"{method}__{task_slug}")
        return cls(cfg=cfg, hash=digest, task_id=task_id, id=f"{safe}__{digest}")

    @property
    def method_name(self):
        return (self.cfg.get("method") or {}).get("name")

    @property
    def task_name(self):
        return (self.cfg.get("task") or {}).get("name")


def job_identity(job_cfg: dict) -> dict:
    """The part of a job's config that determines its result."""
    spec = JobSpec.from_config(job_cfg)
    return {k: spec.cfg.get(k) for k in IDENTITY_KEYS}


def job_hash(job_cfg: dict) -> str:
    return JobSpec.from_config(job_cfg).hash


def job_id(job_cfg: dict) -> str:
    """Deterministic folder name: ``<method>__<task id>__<hash of the identity>``.

    The same settings give the same id whatever the order of a sweep's grid.
    """
    return JobSpec.from_config(job_cfg).id


def _task_id(job_cfg: dict) -> str | None:
    """The task's versioned id (``lasa/Angle-v2``), or None if the task config is invalid."""
    try:
        name, params = split_plugin_cfg(job_cfg.get("task"), "task")
        return registry.make("task", name, params).task_id
    except Exception:
        return None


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

    Returns
    -------
    dict
        The run record as written to ``run.json`` (``exit_code`` says what a
        single run of it exits with); a reused record has ``_reused`` set.

    Raises
    ------
    ConfigError
        For a malformed execution setting (``timeout_s``, ``force``, ...);
        everything that goes wrong in the job itself is recorded instead.
    """
    job_dir = Path(job_dir)
    check_execution_keys(job_cfg)
    spec = JobSpec.from_config(job_cfg)
    existing = finished_record(job_dir)
    if existing is not None and not job_cfg.get("force", False):
        rerun_failed = job_cfg.get("retry_failed", False) and existing["status"] == "failed"
        same_job = existing.get("job_hash") == spec.hash and \
            (existing.get("task") or {}).get("id") == spec.task_id
        cancelled = existing.get("failure_kind") == "cancelled"  # by SLURM: not the job's doing
        if same_job and not rerun_failed and not cancelled:
            existing["_reused"] = True
            return existing
    job_dir.mkdir(parents=True, exist_ok=True)
    (job_dir / "run.json").unlink(missing_ok=True)  # a stale or corrupt record is redone
    for stale in job_dir.glob(".*.tmp"):  # left by a job killed while writing
        stale.unlink(missing_ok=True)

    timeout = float(job_cfg.get("timeout_s") or 0)
    started = time.time()
    if timeout <= 0:
        return execute_job(spec, job_dir, on_stage=on_stage)

    ctx = mp.get_context("fork")
    proc = ctx.Process(target=_child, args=(spec, str(job_dir), os.getpid()), daemon=False)
    try:
        with slurm.stop_signals():  # SLURM's SIGTERM / time-limit signal (no-op elsewhere)
            proc.start()
            proc.join(timeout)
    except slurm.Stopped as stop:
        if proc.pid is not None:
            _kill(proc)
        if stop.kind == "preempted":  # unfinished: submitit requeues it
            slurm.hand_back(stop)
        return finished_record(job_dir) or _write_failure(spec, job_dir, stop.kind,
                                                          stop.message, started)
    if proc.is_alive():
        _kill(proc)
        return _write_failure(spec, job_dir, "timeout",
                              f"job exceeded its time limit of {timeout:g} s and was stopped",
                              started)
    record = finished_record(job_dir)
    if record is None:
        code = proc.exitcode
        why = (f"worker process died with signal {-code}" if code is not None and code < 0
               else f"worker process exited with code {code} without a record")
        return _write_failure(spec, job_dir, "crashed", why, started)
    return record


def _child(spec: JobSpec, job_dir: str, parent_pid: int):
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    slurm.child_ignores_stop_signals()
    _die_with_parent(parent_pid)
    try:
        execute_job(spec, Path(job_dir))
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


#: exit code of a single run, by failure kind (see lfdbench/cli.py); anything else is 1
EXIT_CODES = {"invalid_config": ConfigError.exit_code,
              "InvalidDemonstrationError": InvalidDemonstrationError.exit_code,
              "OutputError": OutputError.exit_code}


def exit_code_for(failure_kind: str | None) -> int:
    """The exit code of a single run that ended with ``failure_kind`` (0 for none)."""
    if failure_kind is None:
        return 0
    if failure_kind.startswith("fit_failed:"):
        return FitFailed.exit_code
    return EXIT_CODES.get(failure_kind, 1)


def _base_record(spec: JobSpec) -> dict:
    method_cfg = spec.cfg.get("method") or {}
    task_cfg = spec.cfg.get("task") or {}
    return {
        "schema": RUN_SCHEMA,
        "job_id": spec.id,
        "job_hash": spec.hash,
        "status": None,
        "failure_kind": None,
        "error": None,
        "exit_code": None,
        "config": spec.cfg,
        "seed": spec.cfg.get("seed"),
        "method": {"name": method_cfg.get("name"),
                   "params": {k: v for k, v in method_cfg.items() if k != "name"}},
        # the id also in records the parent writes for a timed-out or crashed job, so the
        # report puts them in their task's table
        "task": {"name": task_cfg.get("name"), "id": spec.task_id,
                 "params": {k: v for k, v in task_cfg.items() if k != "name"}},
        "metrics": {},
        "metric_notes": {},
        "timings": {},
        "environment": environment_info(),
        "execution": slurm.execution_info(),  # launcher, SLURM job and node (not in the hash)
        "started": now_iso(),
    }


def _describe_plugins(rec: dict, spec: JobSpec):
    """What the report needs to label a run: the plugins' own descriptions.

    Filled in as far as the plugins load, so a record the parent writes for a
    crashed or timed-out job is labelled like the others.
    """
    try:
        cls = registry.get_class("method", spec.method_name)
        rec["method"].update(display_name=cls.label(), order=cls.order)
    except Exception:
        pass
    try:
        task_name, task_params = split_plugin_cfg(spec.cfg.get("task"), "task")
        rec["task"].update(registry.make("task", task_name, task_params).describe())
    except Exception:
        pass


def _write_failure(spec: JobSpec, job_dir, kind, message, started) -> dict:
    rec = _base_record(spec)
    _describe_plugins(rec, spec)
    rec.update(status="failed", failure_kind=kind, error=message)
    rec["timings"]["total_s"] = time.time() - started
    return _finish(rec, job_dir, None)


def _seed_everything(seed: int):
    random.seed(seed)
    np.random.seed(seed % 2**32)


def execute_job(spec: JobSpec, job_dir: Path, *, on_stage=None) -> dict:
    """Run the job in this process and write its records (never raises LfdBenchError).

    BLAS and OpenMP run single-threaded inside a job: its matrices are tiny, and
    with parallel sweep workers on few cores threaded BLAS only adds contention.
    """
    from .threads import single_threaded

    if isinstance(spec, dict):
        spec = JobSpec.from_config(spec)
    with single_threaded():
        return _execute_job(spec, Path(job_dir), on_stage=on_stage)


def _execute_job(spec: JobSpec, job_dir: Path, *, on_stage=None) -> dict:
    stage = on_stage or (lambda s: None)
    t_start = time.time()
    job_cfg = spec.cfg
    rec = _base_record(spec)
    _describe_plugins(rec, spec)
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
        method_cls = registry.get_class("method", method_name)
        method_params = _fill_seed(method_cls, method_params, seed)
        method = registry.make("method", method_name, method_params)
        rec["method"].update(params=method.get_params(), version=method_cls.version,
                             reference=getattr(method_cls, "reference", ""),
                             source=registry.plugin_info("method", method_name).source,
                             time_indexed=bool(method_cls.time_indexed))
        stage("loading task")
        task.load()
        rec["task"].update(version=task.version, n_dims=task.n_dims,
                           fingerprint=task.fingerprint(), protocol=task.protocol(),
                           source=registry.plugin_info("task", task_name).source)
        skip, reason = method.skip(task)
        if skip:
            rec.update(status="skipped", failure_kind="skipped", error=str(reason or "skipped"))
            return _finish(rec, job_dir, t_start)

        models, fit_s, fit_info, fit_demos = {}, {}, {}, {}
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
            models[set_name], fit_demos[set_name] = model, demos
        rec["method"]["choices"] = method.choices() if not models else \
            next(iter(models.values())).choices()
        rec["certificate"] = _certificate_summary(fit_info)

        stage("evaluating")
        t0 = time.perf_counter()
        result = task.evaluate(models, integrator=integrator, seed=seed)
        rec["timings"]["evaluate_s"] = time.perf_counter() - t0
        metrics = dict(result.metrics)
        names = task.metric_names()
        if "TrainingTime" in names:
            metrics["TrainingTime"] = float(sum(fit_s.values()))
        rec["metrics"] = {k: metrics.get(k) for k in names} | {
            k: v for k, v in metrics.items() if k not in names}
        rec["metric_notes"] = result.notes
        rec["details"] = result.details

        for set_name, model in models.items():
            model.save(job_dir / _model_file(set_name, len(models)))
        if job_cfg.get("save_rollouts", True) and result.arrays:
            atomic_write_npz(job_dir / "rollouts.npz", result.arrays)
        if job_cfg.get("figures", True):
            stage("figures")
            rec["figures"] = _write_figures(task, models, fit_demos, result, job_dir, rec)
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


def _model_file(set_name: str, n_sets: int) -> str:
    return "model.pkl" if n_sets == 1 else f"model-{set_name}.pkl"


def _write_figures(task, models, fit_demos, result, job_dir: Path, rec: dict) -> list[str]:
    """The task's figures, then each model's own (a field plot); a figure never fails a job."""
    paths, errors = [], []
    try:
        paths += task.write_figures(models, result, job_dir)
    except Exception as exc:
        errors.append(f"{type(exc).__name__}: {exc}")
    for set_name, model in models.items():
        folder = job_dir if len(models) == 1 else job_dir / f"figures-{set_name}"
        try:
            paths += model.write_figures(fit_demos[set_name], folder) or []
        except Exception as exc:
            errors.append(f"{set_name}: {type(exc).__name__}: {exc}")
    if errors:
        rec["figures_error"] = "; ".join(errors)
    return [str(Path(p).relative_to(job_dir)) for p in paths]


def _finish(rec: dict, job_dir: Path, t_start: float | None) -> dict:
    if t_start is not None:
        rec["timings"]["total_s"] = time.time() - t_start
    rec["exit_code"] = exit_code_for(rec.get("failure_kind") if rec["status"] == "failed" else None)
    rec["finished"] = now_iso()
    rec["complete"] = True
    rec = to_jsonable(rec)
    atomic_write_json(Path(job_dir) / "run.json", rec)
    return rec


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
