"""Run one job: build the task and the method, fit, evaluate, write records.

A job works in its own folder, holding its lock (:func:`lfdbench.records.job_lock`),
and writes, atomically, ``model.pkl`` (one per fit set: ``model.pkl`` for a
single set, ``model-<set>.pkl`` otherwise), ``rollouts.npz``, figures and, last,
``run.json``, which lists every other file with its size and sha256 and marks
the job complete. A job that raises, diverges, returns a non-finite model, exits
or exceeds its time limit is recorded as failed with its reason; it never raises
into the sweep. The one exception is a failure to write the outputs
(:class:`OutputError`): that is no failure of the method, so no record is
written and :func:`run_job` raises it; a rerun redoes the job.

A job with a time limit runs in a forked process that leads its own process
group; the time limit, and the job's end, kill the whole group, so nothing the
job started outlives it.
"""

from __future__ import annotations

import hashlib
import json
import math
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
from .errors import (ConfigError, ContractError, FitFailed, InvalidDemonstrationError,
                     LfdBenchError, OutputError)
from .integrate import (ENGINE_COUNTS, IntegratorSettings, compiled_engine_enabled,
                        warm_up_compiled)
from .records import (FULL_DISK_ERRNOS, RECORD_FORMAT, RUN_SCHEMA, CorruptRecordError,
                      artefact_entry, atomic_write_json, atomic_write_npz, blas_info,
                      check_artefacts, environment_info, job_lock, now_iso, output_error,
                      read_run_record, remove_stale_temps, schema_problem, to_jsonable)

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
    from .configs import config_node

    node = dict(node or {})
    try:
        full = config_node(kind, registry.get_class(kind, node.get("name")))
    except (LfdBenchError, TypeError):
        return node  # an unknown or broken plugin: its failure is recorded by the job
    return {**full, **node}


def _identity_node(kind: str, node):
    """A filled-in plugin node as it enters the job hash: an ``added_params`` entry at its
    declared default is left out (see :class:`lfdbench.params.Parametrised`)."""
    if not isinstance(node, dict):
        return node
    try:
        added = registry.get_class(kind, node.get("name")).added_params
    except (LfdBenchError, TypeError, AttributeError):
        return node
    return {k: v for k, v in node.items() if not (k in added and _same_value(v, added[k]))}


def _same_value(a, b) -> bool:
    return type(a) is type(b) and a == b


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
        identity = {k: _identity_node(k, cfg.get(k)) if k in ("method", "task") else cfg.get(k)
                    for k in IDENTITY_KEYS}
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
    """The complete record in ``job_dir``, or None if absent, corrupt or unfinished.

    Unfinished: a file the record lists is missing or changed (size, sha256).
    A record without an artefact list (written before they were listed) is
    complete as it stands.
    """
    try:
        rec = read_run_record(Path(job_dir) / "run.json")
    except (FileNotFoundError, CorruptRecordError):
        return None
    if check_artefacts(job_dir, rec) is not None:
        return None
    return rec


#: the longest time limit accepted (30 days; beyond, timers overflow)
MAX_TIMEOUT_S = 30 * 24 * 3600.0


def check_output_name(name, what: str = "name"):
    """Reject a ``name`` that would put outputs outside ``output_root``.

    A name is one or more folder names joined by ``/``: no ``..`` or ``.``, no
    absolute path, no empty part, no control characters or backslashes.
    """
    if name is None:
        return
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{what} must be a non-empty folder name, got {name!r}")
    bad = [c for c in name if ord(c) < 32 or ord(c) == 127 or c == "\\"]
    if bad:
        raise ConfigError(f"{what} must not contain control characters or backslashes, "
                          f"got {name!r}")
    if name.startswith("/") or name.startswith("~"):
        raise ConfigError(f"{what} must be a folder name relative to output_root, got {name!r}")
    if any(part in ("", ".", "..") for part in name.split("/")):
        raise ConfigError(f"{what} must stay inside output_root (no '..', '.' or empty parts), "
                          f"got {name!r}")


def check_execution_keys(job_cfg: dict):
    """Reject a malformed execution setting before any job starts or record is touched.

    These settings belong to the command, not to a job's result, so a bad one
    raises :class:`ConfigError` (exit code 2) instead of being recorded as a failed job.
    """
    timeout = job_cfg.get("timeout_s")
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                or not (math.isfinite(timeout) and 0 <= timeout <= MAX_TIMEOUT_S)):
        raise ConfigError(f"timeout_s must be a number of seconds from 0 (no limit) to "
                          f"{MAX_TIMEOUT_S:g} (30 days), got {timeout!r}")
    check_output_name(job_cfg.get("name"))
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
    reused = _reusable(spec, job_cfg, job_dir)
    if reused is not None:
        return reused
    try:
        job_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(job_dir, exc) from None
    with job_lock(job_dir, on_wait=lambda pid: _say_waiting(spec, pid)) as waited:
        # the record as it is now that no other run works on this job: one that run just
        # wrote is its result, whatever force or retry_failed say
        reused = _reusable(spec, {**job_cfg, "force": False, "retry_failed": False} if waited
                           else job_cfg, job_dir)
        if reused is not None:
            return reused
        try:
            (job_dir / "run.json").unlink(missing_ok=True)  # a stale or corrupt record is redone
        except OSError as exc:
            raise output_error(job_dir / "run.json", exc) from None
        remove_stale_temps(job_dir)  # left by a job killed while writing (never a live writer's)
        return _run_locked(spec, job_cfg, job_dir, on_stage)


def _reusable(spec: JobSpec, job_cfg: dict, job_dir: Path) -> dict | None:
    """The record in ``job_dir`` if this run reuses it, else None."""
    existing = finished_record(job_dir)
    if existing is None or job_cfg.get("force", False):
        return None
    if existing.get("failure_kind") in ("OutputError", "cancelled"):
        # an old-style output failure, or a job SLURM cancelled: neither is the job's result
        return None
    rerun_failed = job_cfg.get("retry_failed", False) and existing["status"] == "failed"
    same_job = existing.get("job_hash") == spec.hash and \
        (existing.get("task") or {}).get("id") == spec.task_id
    if same_job and not rerun_failed:
        existing["_reused"] = True
        return existing
    return None


def reusable_record(job_cfg: dict, job_dir: Path) -> dict | None:
    """The record a run of ``job_cfg`` in ``job_dir`` would reuse (no fit, no rollout), else None.

    What a launcher asks before it sends a job elsewhere (a SLURM array): the answer is the
    one :func:`run_job` gives when it starts, with ``force`` and ``retry_failed`` applied.
    """
    return _reusable(JobSpec.from_config(job_cfg), job_cfg, Path(job_dir))


def _say_waiting(spec: JobSpec, pid: int | None):
    who = f" (pid {pid})" if pid else ""
    print(f"lfdbench: job {spec.id} is being run by another lfdbench process{who}; "
          "waiting for it to finish", file=sys.stderr, flush=True)


def _run_locked(spec: JobSpec, job_cfg: dict, job_dir: Path, on_stage) -> dict:
    timeout = float(job_cfg.get("timeout_s") or 0)
    started = time.time()
    if timeout <= 0:
        return execute_job(spec, job_dir, on_stage=on_stage)

    _import_before_fork(spec, job_cfg)
    ctx = mp.get_context("fork")
    reader, writer = ctx.Pipe(duplex=False)
    # fork: on_stage reaches the child as it is (it reports through a file, see lfdbench.progress)
    proc = ctx.Process(target=_child, args=(spec, str(job_dir), os.getpid(), writer, on_stage),
                       daemon=False)
    try:
        with slurm.stop_signals():  # SLURM's SIGTERM / time-limit signal (no-op elsewhere)
            proc.start()
            writer.close()
            try:
                proc.join(timeout)
                timed_out = proc.is_alive()
                if timed_out:
                    _kill_group(proc.pid)
                    proc.join(5)
            finally:
                # whatever the job started goes with it (also when this process is interrupted)
                _kill_group(proc.pid)
                if proc.is_alive():
                    proc.join(5)
    except slurm.Stopped as stop:
        reader.close()
        if stop.kind == "preempted":  # unfinished: submitit requeues it
            slurm.hand_back(stop)
        return finished_record(job_dir) or _write_failure(spec, job_dir, stop.kind,
                                                          stop.message, started)
    try:  # the child's OutputError message, if it sent one (EOF otherwise)
        message = reader.recv() if reader.poll() else None
    except (EOFError, OSError):
        message = None
    reader.close()
    if timed_out:
        return _write_failure(spec, job_dir, "timeout",
                              f"job exceeded its time limit of {timeout:g} s and was stopped",
                              started)
    record = finished_record(job_dir)
    if record is None:
        code = proc.exitcode
        if code == OutputError.exit_code and message:
            raise OutputError(message)
        why = (f"worker process died with signal {-code}" if code is not None and code < 0
               else f"worker process exited with code {code} without a record")
        return _write_failure(spec, job_dir, "crashed", why, started)
    return record


def _compiled_kernels_used(method) -> bool:
    """Whether a method (class or fitted instance) runs its rollouts on compiled kernels (a
    polynomial field, or a compiled field for the stiff fallback) with the engine on."""
    return compiled_engine_enabled() and any(
        callable(getattr(method, hook, None)) for hook in ("polynomial", "compiled_field"))


def _prepare_engines(models: dict, rec: dict):
    """Load the compiled RK45 and BDF before the evaluation times any rollout, if a model
    describes its field as a polynomial (``Method.polynomial``) or as compiled functions
    (``Method.compiled_field``) and the engine is on; record what the load took (from numba's
    disk cache; an empty cache compiles, ~25 s)."""
    if not any(_compiled_kernels_used(m) for m in models.values()):
        return
    from . import _bdf, _rk45

    warm_up_compiled()
    rec["integrator"]["compiled"] = {
        "kernel": "lfdbench._rk45 (numba Dormand-Prince RK45, scipy's algorithm) and "
                  "lfdbench._bdf (numba BDF for the stiff fallback, scipy's algorithm)",
        "numba": _rk45.NUMBA_VERSION, "cache": str(_rk45.cache_folder()),
        "load_s": (_rk45.warm_up_seconds() or 0.0) + (_bdf.warm_up_seconds() or 0.0)}


def _import_before_fork(spec: JobSpec, job_cfg: dict):
    """Import, in this long-lived process, what every forked job would otherwise import again.

    A sweep worker forks one child per job; what the child imports dies with it, so the
    job's plugins, matplotlib (figures), the record schema's validator and the package
    versions of the run record would be loaded anew by every job (0.4-0.95 s each).
    Loaded here once, each child inherits them. Nothing here may fail a job: whatever
    goes wrong is met, and recorded, by the job itself.
    """
    from .records import _validator

    for kind, name in (("method", spec.method_name), ("task", spec.task_name)):
        try:
            registry.get_class(kind, name)
        except Exception:
            pass
    try:
        if _compiled_kernels_used(registry.get_class("method", spec.method_name)):
            warm_up_compiled()  # numba and the compiled RK45 and BDF, once for every job
    except Exception:
        pass
    try:
        from . import _dtw

        _dtw.warm_up()  # min_dtw_distance's kernel (0.5 s to load in a fresh process)
    except Exception:
        pass
    try:
        environment_info()
        _validator()
        if job_cfg.get("figures", True):
            # pyplot too: a task's figures may use it (its import does not pick a backend)
            import matplotlib.backends.backend_agg  # noqa: F401
            import matplotlib.figure  # noqa: F401
            import matplotlib.patches  # noqa: F401
            import matplotlib.pyplot  # noqa: F401

            _draw_once()
    except Exception:
        pass
    _freeze_imported()


_frozen_at = [0]  # len(sys.modules) when this process last froze its objects


def _freeze_imported():
    """Exempt what is loaded now (modules, compiled kernels, caches) from the garbage
    collector's full passes, once per batch of new imports.

    A sweep worker holds ~300,000 objects once the plugins, numba, scipy and matplotlib are
    in; every full collection walks them all (0.18 s CPU, measured with the paper's five
    methods loaded), and joblib's worker runs one after each job, the forked job itself
    whenever its allocations trigger one. Frozen (``gc.freeze``, after a collection so that
    no garbage is frozen), they are skipped; they live as long as the process anyway.
    Freezing again only after new imports keeps the objects of a job's own short-lived
    configuration out of the frozen set.
    """
    import gc

    if len(sys.modules) > _frozen_at[0]:
        gc.collect()
        gc.freeze()
        _frozen_at[0] = len(sys.modules)


_drawn = []


def _draw_once():
    """Render one tiny figure with text, once per process: the fonts and the text layout
    caches a job's first figure would load (about 0.5 s) are then inherited by every job."""
    if _drawn:
        return
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0, 1], [0, 1], label="x")
    ax.set_title("warm-up", fontsize=8)
    ax.legend(fontsize=8)
    fig.savefig(io.BytesIO(), format="png", dpi=20, bbox_inches="tight")
    _drawn.append(True)


def _child(spec: JobSpec, job_dir: str, parent_pid: int, conn, on_stage=None):
    code = 0
    try:
        os.setsid()  # the job's own process group: a timeout kills all it started
    except OSError:
        pass
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    slurm.child_ignores_stop_signals()
    _die_with_parent(parent_pid)
    try:
        execute_job(spec, Path(job_dir), on_stage=on_stage)
    except OutputError as exc:  # no record: the parent raises it
        code = OutputError.exit_code
        try:
            conn.send(str(exc))
        except OSError:
            pass
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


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


def _kill_group(pgid: int | None):
    """SIGKILL every process in the job's process group (its leader is the job process)."""
    if pgid is None:  # never started
        return
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


#: exit code of a single run, by failure kind (see lfdbench/cli.py); anything else is 1
EXIT_CODES = {"invalid_config": ConfigError.exit_code,
              "InvalidDemonstrationError": InvalidDemonstrationError.exit_code,
              "ContractError": ContractError.exit_code,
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
    seed = spec.cfg.get("seed")
    return {
        "schema": RUN_SCHEMA,
        "record_format": RECORD_FORMAT,
        "job_id": spec.id,
        "job_hash": spec.hash,
        "status": None,
        "failure_kind": None,
        "error": None,
        "exit_code": None,
        "config": spec.cfg,
        # as given (a failed job records a wrong one), but always a scalar
        "seed": seed if seed is None or isinstance(seed, (str, int, float, bool)) else repr(seed),
        "method": {"name": _name_or_none(method_cfg.get("name")),
                   "params": {k: v for k, v in method_cfg.items() if k != "name"}},
        # the id also in records the parent writes for a timed-out or crashed job, so the
        # report puts them in their task's table
        "task": {"name": _name_or_none(task_cfg.get("name")), "id": spec.task_id,
                 "params": {k: v for k, v in task_cfg.items() if k != "name"}},
        "metrics": {},
        "metric_notes": {},
        "timings": {},
        "environment": environment_info(),
        "execution": slurm.execution_info(),  # launcher, SLURM job and node (not in the hash)
        "started": now_iso(),
    }


def _name_or_none(name):
    return None if name is None or name == "" else str(name)


def _describe_plugins(rec: dict, spec: JobSpec, task=None):
    """What the report needs to label a run: the plugins' own descriptions.

    Filled in as far as the plugins load, so a record the parent writes for a
    crashed or timed-out job is labelled like the others; ``task`` is the job's
    task when it is already built.
    """
    from .citations import plugin_citations

    try:
        cls = registry.get_class("method", spec.method_name)
        rec["method"].update(display_name=cls.label(), order=cls.order,
                             citations=plugin_citations(cls))
    except Exception:
        pass
    try:
        if task is None:
            task_name, task_params = split_plugin_cfg(spec.cfg.get("task"), "task")
            task = registry.make("task", task_name, task_params)
        rec["task"].update(task.describe())
        # a describe() of its own may leave these out
        rec["task"].setdefault("citations", plugin_citations(type(task)))
        rec["task"].setdefault("data_licence", getattr(task, "data_licence", ""))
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


class _PluginExit(Exception):
    """A plugin raised SystemExit or KeyboardInterrupt (not a real Ctrl-C)."""


def _execute_job(spec: JobSpec, job_dir: Path, *, on_stage=None) -> dict:
    """Run the job, turning SystemExit and KeyboardInterrupt raised by plugin code into a
    recorded failure (``failure_kind`` "exit"); a real Ctrl-C (SIGINT) still stops the run."""
    interrupted = []
    previous = None
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        def on_sigint(signum, frame):
            interrupted.append(signum)
            raise KeyboardInterrupt

        try:
            previous = signal.signal(signal.SIGINT, on_sigint)
        except ValueError:  # not the main thread: no handler of ours
            previous = None
    try:
        return _execute_job_body(spec, job_dir, on_stage, interrupted)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _execute_job_body(spec: JobSpec, job_dir: Path, on_stage, interrupted: list) -> dict:
    stage = on_stage or (lambda s: None)
    t_start = time.time()
    job_cfg = spec.cfg
    rec = _base_record(spec)
    seed = job_cfg.get("seed", 0)
    task = None
    written: list[Path] = []
    try:
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(f"seed must be an integer, got {seed!r}")
        _seed_everything(seed)
        integrator = IntegratorSettings(**dict(job_cfg.get("integrator") or {}))
        rec["integrator"] = integrator.as_dict()
        method_name, method_params = split_plugin_cfg(job_cfg.get("method"), "method")
        task_name, task_params = split_plugin_cfg(job_cfg.get("task"), "task")
        task = registry.make("task", task_name, task_params)
        _describe_plugins(rec, spec, task)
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
        _prepare_engines(models, rec)
        engines_before = ENGINE_COUNTS.copy()
        t0 = time.perf_counter()
        result = task.evaluate(models, integrator=integrator, seed=seed)
        rec["timings"]["evaluate_s"] = time.perf_counter() - t0
        # which engine integrated the evaluation's rollouts (a record, not part of the job hash)
        rec["integrator"]["engines"] = dict(sorted((ENGINE_COUNTS - engines_before).items()))
        metrics = dict(result.metrics)
        names = task.metric_names()
        if "TrainingTime" in names:
            metrics["TrainingTime"] = float(sum(fit_s.values()))
        rec["metrics"] = {k: metrics.get(k) for k in names} | {
            k: v for k, v in metrics.items() if k not in names}
        rec["metric_notes"] = result.notes
        rec["details"] = result.details

        for set_name, model in models.items():
            written.append(model.save(job_dir / _model_file(set_name, len(models))))
        if job_cfg.get("save_rollouts", True) and result.arrays:
            written.append(atomic_write_npz(job_dir / "rollouts.npz", result.arrays))
        if job_cfg.get("figures", True):
            stage("figures")
            rec["figures"] = _write_figures(task, models, fit_demos, result, job_dir, rec)
            written += [job_dir / f for f in rec["figures"]]
        rec["status"] = "ok"
    except OutputError:
        raise  # the outputs, not the method, failed: no record (see run_job)
    except OSError as exc:
        if exc.errno in FULL_DISK_ERRNOS:  # a plugin's own write met a full disk
            raise output_error(exc.filename or job_dir, exc) from None
        rec.update(status="failed", failure_kind="exception",
                   error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    except (SystemExit, KeyboardInterrupt) as exc:
        if interrupted:
            raise  # a real Ctrl-C stops the run
        what = (f"sys.exit({exc.code!r})" if isinstance(exc, SystemExit)
                else "KeyboardInterrupt")
        rec.update(status="failed", failure_kind="exit",
                   error=f"the job's plugin code raised {what}; the job was stopped and the "
                         "sweep goes on", traceback=traceback.format_exc())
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
    if task is None:  # the job failed before its task was built: label it as far as possible
        _describe_plugins(rec, spec)
    return _finish(rec, job_dir, t_start, written if rec["status"] == "ok" else ())


def _model_file(set_name: str, n_sets: int) -> str:
    return "model.pkl" if n_sets == 1 else f"model-{set_name}.pkl"


def _write_figures(task, models, fit_demos, result, job_dir: Path, rec: dict) -> list[str]:
    """The task's figures, then each model's own (a field plot); a figure never fails a job."""
    paths, errors = [], []
    try:
        paths += task.write_figures(models, result, job_dir)
    except Exception as exc:
        _raise_if_output_error(exc, job_dir)
        errors.append(f"{type(exc).__name__}: {exc}")
    for set_name, model in models.items():
        folder = job_dir if len(models) == 1 else job_dir / f"figures-{set_name}"
        try:
            paths += model.write_figures(fit_demos[set_name], folder) or []
        except Exception as exc:
            _raise_if_output_error(exc, folder)
            errors.append(f"{set_name}: {type(exc).__name__}: {exc}")
    if errors:
        rec["figures_error"] = "; ".join(errors)
    return [str(Path(p).relative_to(job_dir)) for p in paths]


def _raise_if_output_error(exc: Exception, folder: Path):
    """A figure never fails a job, but a full disk while writing one is an output failure."""
    if isinstance(exc, OutputError):
        raise exc
    if isinstance(exc, OSError) and exc.errno in FULL_DISK_ERRNOS:
        raise output_error(exc.filename or folder, exc) from None


def _finish(rec: dict, job_dir: Path, t_start: float | None, written=()) -> dict:
    """Write ``run.json`` last, listing every file the job wrote (size, sha256).

    A record that would not fit the record schema (a plugin returned a metric
    no table can show, say) is written as a failure naming the field instead,
    so that no run.json is ever one its readers reject.
    """
    job_dir = Path(job_dir)
    if t_start is not None:
        rec["timings"]["total_s"] = time.time() - t_start
    if isinstance(rec.get("environment"), dict):
        # the BLAS libraries as the job leaves them: a plugin may load its own (SCS ships one,
        # and its iterates depend on that library's kernels)
        rec["environment"] = {**rec["environment"], "blas": blas_info()}
    artefacts = {}
    for path in written:
        path = Path(path)
        try:
            artefacts[str(path.relative_to(job_dir))] = artefact_entry(path)
        except (OSError, ValueError):
            pass  # a figure a plugin reported but did not write: nothing to check
    rec["artefacts"] = artefacts
    rec["exit_code"] = exit_code_for(rec.get("failure_kind") if rec["status"] == "failed" else None)
    rec["finished"] = now_iso()
    rec["complete"] = True
    rec = to_jsonable(rec)
    problem = schema_problem(rec)
    if problem is not None:
        rec.update(status="failed", failure_kind="ContractError", metrics={}, metric_notes={},
                   details=None, certificate=None, figures=None,
                   error=f"the job's run record does not fit the record schema ({problem}); "
                         "a plugin returned a value of the wrong kind",
                   exit_code=ContractError.exit_code)
        rec = to_jsonable(rec)
        if schema_problem(rec) is not None:  # a wrong kind outside what a plugin fills in
            raise LfdBenchError(f"cannot make a valid run record for {rec['job_id']}: {problem}")
    atomic_write_json(job_dir / "run.json", rec)
    return rec


#: method parameters that take the job's seed when a run leaves them unset
SEED_PARAMS = ("random_state", "seed")


def _fill_seed(method_cls, params: dict, seed: int) -> dict:
    """Give a method's ``random_state``/``seed`` parameter the job seed when unset."""
    params = dict(params)
    for key in SEED_PARAMS:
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
            V = np.asarray(model.predict(X))
        if V.dtype.kind != "f" or V.shape != X.shape:
            raise ContractError(f"the fitted model for {set_name!r}: predict must return real "
                                f"floating-point velocities of shape {X.shape}, got "
                                f"{V.dtype} of shape {V.shape}")
        ok = bool(np.all(np.isfinite(V)))
    if not ok:
        raise _FitFailed("nonfinite_model",
                         f"the fitted model for {set_name!r} gives NaN or inf velocities at the "
                         "training states; metrics were not computed")
