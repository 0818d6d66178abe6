"""Hydra callbacks: every job checked before any starts, the sweep manifest (for "k of N"
progress), the live progress display, and the end-of-sweep report and summary."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from .errors import LfdBenchError, OutputError, UnfinishedJobsError
from .records import atomic_write_json, job_lock, machine_summary, now_iso

#: the sweep's manifest in its folder: command, job count, start, and at the end its wall time
MANIFEST = ".lfdbench_sweep.json"

#: what the command exits with after a sweep (set by the end-of-sweep callback; see lfdbench.cli)
_SWEEP_EXIT = {"code": 0}


#: jobs a launcher saw end without a result, so without a record: (job id, why)
_UNFINISHED: list[tuple[str, str]] = []


def reset_sweep_exit_code():
    _SWEEP_EXIT["code"] = 0
    _UNFINISHED.clear()


def note_unfinished(job_id: str, reason: str):
    """Told by a launcher (lfdbench's SLURM launcher): job ``job_id`` ended without a result.

    The sweep goes on; at its end the report is written from the records there are and the
    command exits with :class:`~lfdbench.errors.UnfinishedJobsError`'s code.
    """
    _UNFINISHED.append((job_id, reason))


def sweep_exit_code() -> int:
    """0, or the exit code of what went wrong at the end of the last sweep in this process."""
    return _SWEEP_EXIT["code"]


def _fail_sweep(code: int, message: str):
    print(f"lfdbench: error: {message}", file=sys.stderr, flush=True)
    if _SWEEP_EXIT["code"] in (0, 1) or code == OutputError.exit_code:
        _SWEEP_EXIT["code"] = code


def _sweep_key(command: str) -> str:
    """What makes two sweep commands the same sweep: the experiment overlay, if any."""
    overlays = [tok for tok in command.split() if tok.startswith("+experiment=")]
    return " ".join(overlays) or command


def _this_process() -> dict:
    """Who writes the report: the sweep's own process (under SLURM: the submitting one)."""
    import os
    import socket

    return {"host": socket.gethostname(), "pid": os.getpid(),
            "slurm_job_id": os.environ.get("SLURM_JOB_ID")}


class SweepReport(Callback):
    """Checks every job first, then writes ``.lfdbench_sweep.json`` at the start and the
    tables and a summary at the end of a sweep."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        from .app import _job_cfg_from_root
        from .validate import Abort, check_jobs

        try:
            check_jobs([_job_cfg_from_root(config)])  # before Hydra makes the run's folder
        except LfdBenchError as exc:
            raise Abort(exc) from None

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        from . import progress
        from .validate import Abort, check_sweep

        reset_sweep_exit_code()
        if str(config.hydra.launcher.get("_target_")).endswith(".SlurmLauncher"):
            from .slurm import use_state_watcher

            use_state_watcher()  # job states from scontrol where sacct has no accounting
        try:
            n_jobs = check_sweep(config)  # InvalidJobsError (exit 2) before any folder is made
        except LfdBenchError as exc:
            raise Abort(exc) from None
        try:
            sweep_dir = Path(config.hydra.sweep.dir)
        except Exception:  # a bad name or setting: the sweeper reports it, once, next
            return
        progress.reset(sweep_dir)
        self._started = time.time()
        self._run_id = f"{os.getpid()}@{self._started:.6f}"
        command = "lfdbench " + " ".join(sys.argv[1:])
        try:
            with _manifest_lock(sweep_dir):
                try:  # other experiments in this folder (e.g. iiwa_fig6 + iiwa_fig6_vfp) stay listed
                    before = json.loads((sweep_dir / MANIFEST).read_text())
                    # so does a run of the same command that is still going (it records its own)
                    earlier = [m for m in before.pop("earlier", []) + [before]
                               if _sweep_key(m.get("command", "")) != _sweep_key(command)
                               or _running(m)]
                except (OSError, ValueError, AttributeError, TypeError):
                    earlier = []
                atomic_write_json(sweep_dir / MANIFEST,
                                  {"n_jobs": n_jobs, "command": command,
                                   "started": now_iso(), "run_id": self._run_id,
                                   "earlier": earlier})
        except OutputError:  # the sweeper's own folder creation reports it, once, next
            pass
        launcher = config.hydra.get("launcher") or {}
        live = bool(config.get("progress", True)) and sys.stderr.isatty()
        progress.current = progress.SweepMonitor(
            sweep_dir, n_jobs, name=sweep_dir.name, workers=launcher.get("n_jobs") or 1,
            live=live).start()

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        from . import progress
        from .report import write_report

        sweep_dir = Path(config.hydra.sweep.dir)
        manifest = sweep_dir / MANIFEST
        started = getattr(self, "_started", None)
        if started is not None and manifest.is_file():
            try:
                launcher = config.hydra.get("launcher") or {}
                mine = dict(finished=now_iso(), wall_s=round(time.time() - started, 1),
                            workers=launcher.get("n_jobs") or launcher.get("array_parallelism"),
                            machine=machine_summary(), report_by=_this_process())
                with _manifest_lock(sweep_dir):
                    made = json.loads(manifest.read_text())
                    _record_wall_time(made, getattr(self, "_run_id", None), mine)
                    atomic_write_json(manifest, made)
            except (OSError, ValueError, OutputError, AttributeError, TypeError) as exc:
                print(f"lfdbench: could not record the sweep's wall time: {exc}", file=sys.stderr)
        monitor, progress.current = progress.current, None
        if monitor is not None:
            monitor.stop()
        try:
            (sweep_dir / progress.STATUS_DIR).rmdir()  # empty once every job has finished
        except OSError:
            pass
        unrecorded = unrecorded_jobs(sweep_dir, started) if started is not None else []
        if unrecorded:
            _fail_sweep(OutputError.exit_code,
                        f"{len(unrecorded)} job(s) of this sweep have no record because their "
                        f"outputs could not be written ({', '.join(unrecorded[:3])}"
                        + (", ..." if len(unrecorded) > 3 else "") + "); free space or fix "
                        "the folder and run the same command again to redo exactly those")
        if _UNFINISHED:
            shown = "; ".join(f"{job}: {why}" for job, why in _UNFINISHED[:3])
            _fail_sweep(UnfinishedJobsError.exit_code,
                        f"{len(_UNFINISHED)} job(s) of this sweep ended without a result and "
                        f"have no record ({shown}" + ("; ..." if len(_UNFINISHED) > 3 else "")
                        + "); run the same command again to redo exactly those")
        try:
            written = write_report(sweep_dir)
        except LfdBenchError as exc:
            if unrecorded:  # no records to report: the output error above is the sweep's exit
                print(f"lfdbench: no tables: {exc}", file=sys.stderr)
                return
            _fail_sweep(exc.exit_code, f"the end-of-sweep report failed ({exc}); the tables "
                        f"under {sweep_dir} are not up to date")
            return
        except Exception as exc:  # Hydra would reduce it to a warning and exit 0
            _fail_sweep(1, f"the end-of-sweep report failed ({type(exc).__name__}: {exc}); the "
                        f"tables under {sweep_dir} are not up to date")
            return
        for path in written:
            print(f"wrote {path}")
        if monitor is not None:
            print(monitor.summary(sweep_dir if written else None), flush=True)


def _manifest_lock(sweep_dir: Path):
    """The sweep folder's lock (``.lfdbench.lock`` there), held while the manifest is rewritten."""
    from .records import output_error

    try:
        sweep_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(sweep_dir, exc) from None
    return job_lock(sweep_dir)


def _running(entry: dict) -> bool:
    """Whether a manifest entry belongs to a sweep that has not finished and whose process lives."""
    if not isinstance(entry, dict) or entry.get("finished"):
        return False
    try:
        pid = int(str(entry.get("run_id", "")).split("@")[0])
        os.kill(pid, 0)
        return pid != os.getpid()
    except (ValueError, ProcessLookupError):
        return False
    except PermissionError:
        return True


def _record_wall_time(made: dict, run_id, mine: dict):
    """Put this sweep's end into its own manifest entry, wherever a concurrent sweep moved it."""
    if made.get("run_id") == run_id or run_id is None:
        made.update(mine)
        return
    for entry in made.get("earlier") or []:
        if isinstance(entry, dict) and entry.get("run_id") == run_id:
            entry.update(mine)
            return
    made.setdefault("earlier", []).append({"command": "lfdbench " + " ".join(sys.argv[1:]),
                                           "run_id": run_id, **mine})


def unrecorded_jobs(sweep_dir: Path, since: float) -> list[str]:
    """Job folders whose job ran in this sweep (took its lock since ``since``) but left no
    complete record: their outputs could not be written. A job still held by another run is not
    counted."""
    from .records import lock_held, lock_taken_since
    from .runner import finished_record

    out = []
    try:
        folders = sorted(p for p in sweep_dir.iterdir() if p.is_dir())
    except OSError:
        return out
    for folder in folders:
        if lock_taken_since(folder, since) and not lock_held(folder) and \
                finished_record(folder) is None:
            out.append(folder.name)
    return out
