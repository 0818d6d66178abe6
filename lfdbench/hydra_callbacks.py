"""Hydra callbacks: the sweep manifest (for "k of N" progress) and the end-of-sweep report."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Glob
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from .errors import OutputError
from .records import atomic_write_json, machine_summary, now_iso

#: the sweep's manifest in its folder: command, job count, start, and at the end its wall time
MANIFEST = ".lfdbench_sweep.json"


def count_sweep_jobs(config: DictConfig) -> int | None:
    """Number of jobs the basic sweeper will launch (cartesian product of the sweeps)."""
    try:
        # the experiment's sweeper params first: a command-line override of the same key wins
        params = config.hydra.sweeper.get("params") or {}
        overrides = [f"{k}={v}" for k, v in params.items()]
        overrides += list(config.hydra.overrides.task)
        parsed = OverridesParser.create().parse_overrides(overrides)
        sizes = {}
        for ov in parsed:
            if ov.is_sweep_override():
                if isinstance(ov.value(), Glob):
                    from hydra.core.global_hydra import GlobalHydra

                    loader = GlobalHydra.instance().config_loader()
                    options = loader.get_group_options(ov.get_key_element())
                    sizes[ov.get_key_element()] = len(ov.value().filter(options))
                else:
                    sizes[ov.get_key_element()] = len(list(ov.sweep_string_iterator()))
            else:
                sizes.setdefault(ov.get_key_element(), 1)
        return int(math.prod(sizes.values())) if sizes else 1
    except Exception:  # progress then shows "[k]" without a total
        return None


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
    """Writes ``.lfdbench_sweep.json`` at the start and the tables at the end of a sweep."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        if "submitit_launcher.SlurmLauncher" in str(config.hydra.launcher.get("_target_")):
            from .slurm import use_state_watcher

            use_state_watcher()  # job states from scontrol where sacct has no accounting
        try:
            (sweep_dir / ".lfdbench_progress").unlink(missing_ok=True)
        except OSError:  # an unusable folder is reported once, by the sweeper, next
            pass
        self._started = time.time()
        command = "lfdbench " + " ".join(sys.argv[1:])
        try:  # other experiments writing into this folder (e.g. iiwa_fig6 + iiwa_fig6_vfp) stay listed
            before = json.loads((sweep_dir / MANIFEST).read_text())
            earlier = [m for m in before.pop("earlier", []) + [before]
                       if _sweep_key(m.get("command", "")) != _sweep_key(command)]
        except (OSError, ValueError, AttributeError):
            earlier = []
        try:
            atomic_write_json(sweep_dir / MANIFEST,
                              {"n_jobs": count_sweep_jobs(config), "command": command,
                               "started": now_iso(), "earlier": earlier})
        except OutputError:  # the sweeper's own folder creation reports it, once, next
            pass

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        from .report import write_report

        sweep_dir = Path(config.hydra.sweep.dir)
        manifest = sweep_dir / MANIFEST
        started = getattr(self, "_started", None)
        if started is not None and manifest.is_file():
            try:
                made = json.loads(manifest.read_text())
                launcher = config.hydra.get("launcher") or {}
                made.update(finished=now_iso(), wall_s=round(time.time() - started, 1),
                            workers=launcher.get("n_jobs") or launcher.get("array_parallelism"),
                            machine=machine_summary(), report_by=_this_process())
                atomic_write_json(manifest, made)
            except (OSError, ValueError, OutputError) as exc:
                print(f"lfdbench: could not record the sweep's wall time: {exc}", file=sys.stderr)
        written = write_report(sweep_dir)
        for path in written:
            print(f"wrote {path}")
