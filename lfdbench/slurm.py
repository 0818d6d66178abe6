"""SLURM support: where a job ran, SLURM's stop signals, and job states without ``sacct``.

- :func:`execution_info` is the ``execution`` block of a run record (launcher, SLURM job
  id, array ids, node); it is not part of a job's identity or hash.
- :func:`stop_signals` is used by the runner around the wait for a forked job under SLURM:
  SLURM ends a job with SIGTERM and, KillWait seconds later, SIGKILL (on ``scancel``, at
  the time limit, on preemption), and submitit asks for a signal (USR2 by default)
  ``signal_delay_s`` before the time limit. The job process then stops its forked job and
  records it: ``timeout`` at the time limit, ``cancelled`` otherwise (a cancelled job is
  redone by the next run: the cancellation says nothing about the job). Preemption is left
  to submitit (requeue), with no record.
- :class:`StateWatcher` replaces submitit's ``sacct``-based job watcher where ``sacct``
  cannot answer (a cluster without slurmdbd: "Slurm accounting storage is disabled"): it
  reads the states from ``scontrol show job`` instead of warning every few seconds.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from contextlib import contextmanager
from datetime import datetime

#: environment variables recorded in a run record's ``execution`` block
SLURM_ENV = {"job_id": "SLURM_JOB_ID", "array_job_id": "SLURM_ARRAY_JOB_ID",
             "array_task_id": "SLURM_ARRAY_TASK_ID", "node": "SLURMD_NODENAME"}
#: set by the Hydra app: the launcher choice (basic, local_parallel, slurm, ...)
LAUNCHER_ENV = "LFDBENCH_LAUNCHER"


def under_slurm() -> bool:
    return "SLURM_JOB_ID" in os.environ


def execution_info() -> dict:
    """Where and how this job runs: launcher, host and, under SLURM, job ids and node."""
    import socket

    info = {"launcher": os.environ.get(LAUNCHER_ENV, "api"), "host": socket.gethostname()}
    if under_slurm():
        info["slurm"] = {k: os.environ.get(v) for k, v in SLURM_ENV.items()}
    return info


class Stopped(BaseException):
    """SLURM is ending this job: ``kind`` is ``timeout``, ``cancelled`` or ``preempted``."""

    def __init__(self, kind: str, message: str, signum: int):
        super().__init__(message)
        self.kind, self.message, self.signum = kind, message, signum


#: a USR signal this close to the time limit (s) is submitit's time-limit warning
USR_SIGNAL_WINDOW_S = 15 * 60


def _usr_signal() -> int:
    return getattr(signal, "SIG" + os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2"))


def job_times(job_id: str | None = None) -> dict:
    """``JobState``, ``StartTime``, ``TimeLimit`` ... of a job from ``scontrol`` ({} if unknown)."""
    job_id = job_id or os.environ.get("SLURM_JOB_ID")
    try:
        out = subprocess.run(["scontrol", "show", "job", "-o", str(job_id)], capture_output=True,
                             text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return dict(re.findall(r"(\w+)=(\S*)", out.splitlines()[0])) if out.strip() else {}


def _seconds(limit: str) -> float | None:
    """SLURM's ``[days-]hours:minutes:seconds`` (or ``minutes``) in seconds."""
    m = re.fullmatch(r"(?:(\d+)-)?(?:(\d+):)?(\d+):(\d+)", limit or "")
    if m:
        d, h, mi, s = (int(x or 0) for x in m.groups())
        return ((d * 24 + h) * 60 + mi) * 60 + s
    return float(limit) * 60 if (limit or "").isdigit() else None


def time_left(info: dict | None = None) -> tuple[float | None, str]:
    """Seconds until this job's SLURM time limit (None if unknown), and the limit as text."""
    info = job_times() if info is None else info
    limit = _seconds(info.get("TimeLimit", ""))
    try:
        start = datetime.fromisoformat(info["StartTime"]).timestamp()
    except (KeyError, ValueError):
        return None, info.get("TimeLimit", "?")
    return (None if limit is None else start + limit - time.time()), info.get("TimeLimit", "?")


def classify(signum: int) -> Stopped:
    """Why SLURM sent ``signum`` to this job: time limit, cancellation or preemption."""
    name = signal.Signals(signum).name
    info = job_times()
    left, limit = time_left(info)
    if signum == _usr_signal():
        # submitit's --signal=USR2@signal_delay_s (120 s in hydra's launcher config): SLURM
        # sends it up to a minute early; further from the limit it means a preemption
        if left is None or left <= USR_SIGNAL_WINDOW_S:
            return Stopped("timeout", f"job reached SLURM's time limit of {limit} "
                           f"({name} {max(left or 0, 0):.0f} s before it) and was stopped", signum)
        return Stopped("preempted", f"job was preempted by SLURM ({name})", signum)
    if info.get("Reason") == "TimeLimit" or (left is not None and left <= 5):
        return Stopped("timeout", f"job reached SLURM's time limit of {limit} and was stopped "
                       f"({name})", signum)
    return Stopped("cancelled", f"cancelled by SLURM ({name}: scancel or preemption)", signum)


@contextmanager
def stop_signals():
    """Under SLURM, turn SIGTERM and submitit's signal into :class:`Stopped` in this block.

    Elsewhere it does nothing (a SIGTERM then ends the process as before, and its job
    process dies with it, unrecorded).
    """
    if not under_slurm():
        yield
        return
    previous = {}

    def handler(signum, frame):
        for s, h in previous.items():  # one stop per job; a second signal changes nothing
            signal.signal(s, signal.SIG_IGN)
        stop = classify(signum)
        stop.previous = previous.get(signum)
        raise stop

    for s in (signal.SIGTERM, _usr_signal()):
        previous[s] = signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def hand_back(stop: Stopped):
    """After a preemption: let submitit handle the signal (it requeues the job), else exit."""
    handler = getattr(stop, "previous", None)
    if callable(handler):
        handler(stop.signum, None)
    raise SystemExit(1)


def child_ignores_stop_signals():
    """In the forked job process: SLURM's signals are its parent's to handle."""
    if under_slurm():
        for s in (signal.SIGTERM, _usr_signal(), signal.SIGCONT):
            signal.signal(s, signal.SIG_IGN if s != signal.SIGCONT else signal.SIG_DFL)


# -- job states without sacct ---------------------------------------------------------------
def _watcher_class():
    from submitit.slurm.slurm import SlurmInfoWatcher

    class StateWatcher(SlurmInfoWatcher):
        """submitit's watcher, with ``scontrol show job`` where ``sacct`` cannot answer.

        slurmctld keeps finished jobs for MinJobAge seconds (300 by default), which is
        much longer than the watcher's polling interval.
        """

        use_sacct: bool | None = None  # None: not tried yet

        def update(self) -> None:
            if self.use_sacct is None:
                self.use_sacct = sacct_works()
            if self.use_sacct:
                return super().update()
            to_check = {x.split("_")[0] for x in self._registered - self._finished}
            if not to_check:
                return
            self._num_calls += 1
            lines = ["JobID|State|NodeList"]
            for jid in sorted(to_check):
                try:
                    out = subprocess.run(["scontrol", "show", "job", "-o", jid],
                                         capture_output=True, text=True, timeout=30).stdout
                except (OSError, subprocess.SubprocessError):
                    continue
                lines += [_sacct_line(line) for line in out.splitlines() if "JobId=" in line]
            info = self.read_info("\n".join(lines))
            for job_id in self._registered - self._finished - info.keys():
                if _unknown_to_slurm(job_id):
                    info[job_id] = {"JobID": job_id, "State": NOT_FOUND, "NodeList": ""}
            self._info_dict.update(info)
            self._last_status_check = time.time()
            for job_id in self._registered - self._finished:
                if self.is_done(job_id, mode="cache"):
                    self._finished.add(job_id)

    return StateWatcher


#: the state given to a job ``scontrol`` no longer knows: an array task cancelled while
#: pending leaves no record at all (its array's pending range just shrinks), and a finished
#: job is forgotten MinJobAge seconds after its end. Either way it is done: submitit then
#: finds its result, or reports it ended without one.
NOT_FOUND = "NOT_FOUND"


def _unknown_to_slurm(job_id: str) -> bool:
    try:
        out = subprocess.run(["scontrol", "show", "job", "-o", job_id], capture_output=True,
                             text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False  # no answer is not an answer: ask again at the next poll
    return out.returncode != 0 and "not found" in (out.stderr + out.stdout).lower()


def _sacct_line(line: str) -> str:
    """One ``scontrol show job -o`` line as a ``sacct -o JobID,State,NodeList -P`` line."""
    f = dict(re.findall(r"(\w+)=(\S*)", line))
    job = f.get("JobId", "")
    if f.get("ArrayJobId") and f.get("ArrayTaskId"):
        task = f["ArrayTaskId"].split("%")[0]
        job = f"{f['ArrayJobId']}_{task}" if task.isdigit() else f"{f['ArrayJobId']}_[{task}]"
    return f"{job}|{f.get('JobState', 'UNKNOWN')}|{f.get('NodeList', '')}"


def sacct_works() -> bool:
    try:
        subprocess.run(["sacct", "-n", "-j", "1", "-o", "JobID"], capture_output=True,
                       timeout=30, check=True)
        return True
    except (OSError, subprocess.SubprocessError):
        return False


def use_state_watcher():
    """Make submitit follow SLURM jobs with :class:`StateWatcher` (in the sweep process)."""
    from submitit.slurm import slurm as submitit_slurm

    if not type(submitit_slurm.SlurmJob.watcher).__name__ == "StateWatcher":
        submitit_slurm.SlurmJob.watcher = _watcher_class()(delay_s=600)
