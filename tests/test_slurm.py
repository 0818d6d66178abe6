"""Sweeps on a real SLURM cluster: the single-node one of ``scripts/slurm_local.sh``.

These tests run only where that cluster is up (``bash scripts/slurm_local.sh start``, which
``scripts/test.sh`` does where it can); elsewhere they skip, saying why. Jobs are tiny
(LASA on a 2 x 2 grid, the toy plugin's methods) and the launcher is
``hydra/launcher=slurm_local`` (partition ``debug``, 2 jobs at a time).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from lfdbench.records import read_run_record

from conftest import run_cli


def _cluster_down_reason() -> str | None:
    if shutil.which("sinfo") is None:
        return "no SLURM here (sinfo absent): run `bash scripts/slurm_local.sh start` as root"
    try:
        out = subprocess.run(["sinfo", "-h", "-p", "debug", "-t", "idle,mix,alloc", "-o", "%n"],
                             capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"sinfo failed ({exc})"
    if out.returncode != 0 or not out.stdout.strip():
        return ("no SLURM partition `debug` up (`bash scripts/slurm_local.sh start`): "
                + (out.stderr.strip() or "no node idle or allocated"))
    return None


_DOWN = _cluster_down_reason()
pytestmark = pytest.mark.skipif(_DOWN is not None, reason=_DOWN or "")

SLURM = "hydra/launcher=slurm_local"
FAST = ["task.horizon_factor=3", "task.grid_per_axis=2", "figures=false"]
TIMINGS = ("TrainingTime", "IntegrationSpeed")  # measured, not computed: they differ run to run


def _records(folder: Path) -> dict[str, dict]:
    return {p.parent.name: read_run_record(p) for p in folder.glob("*/run.json")}


def _wait_for(condition, what: str, timeout: float = 240.0):
    deadline = time.time() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.time() > deadline:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.5)


def _start(args: list[str], cwd: Path, tag: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "lfdbench.cli", *args], cwd=cwd,
                            stdout=open(cwd / f"{tag}.out", "w"),
                            stderr=open(cwd / f"{tag}.err", "w"), start_new_session=True,
                            env=os.environ.copy())


def _array_ids(sweep: Path) -> set[str]:
    """The SLURM array job ids a sweep submitted (its submitit folders are named by them)."""
    return {p.name.split("_")[0] for p in (sweep / ".submitit").glob("*_*") if p.is_dir()}


def _in_queue(array_id: str) -> list[str]:
    out = subprocess.run(["squeue", "-h", "-r", "-j", array_id, "-o", "%i %T"],
                         capture_output=True, text=True).stdout
    return out.split("\n") if out.strip() else []


def _forked(job_id: str) -> bool:
    """Whether SLURM job ``job_id`` runs a forked lfdbench job (a submitit process's copy)."""
    out = subprocess.run(["scontrol", "listpids", job_id], capture_output=True, text=True).stdout
    pids = {int(w[0]) for w in (line.split() for line in out.splitlines()[1:]) if w}
    procs = {}  # pid: (parent pid, command line) of submitit's job processes
    for pid in pids:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            ppid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if b"submitit.core._submit" in cmd and not cmd.startswith(b"srun"):
            procs[pid] = (ppid, cmd)
    return any(ppid in procs and procs[ppid][1] == cmd for ppid, cmd in procs.values())


def _task_running(sweep: Path, task: int) -> str | None:
    """The SLURM id ``<array>_<task>`` once that array task runs its forked job."""
    for aid in _array_ids(sweep):
        out = subprocess.run(["squeue", "-h", "-r", "-j", aid, "-o", "%i %A %T"],
                             capture_output=True, text=True).stdout.split("\n")
        for line in out:
            words = line.split()
            if len(words) == 3 and words[0] == f"{aid}_{task}" and words[2] == "RUNNING" \
                    and _forked(words[1]):
                return words[0]
    return None


# -- 1. the same records and tables as joblib; the report once, on the submitting side -----
def test_slurm_sweep_gives_the_joblib_records_and_one_report(tmp_path):
    grid = ["-m", "method=vfp,dmp", "task=lasa", "task.shape=Angle,GShape,JShape", *FAST,
            f"output_root={tmp_path}"]
    proc = _start([*grid, SLURM, "name=slurm"], tmp_path, "slurm")
    assert proc.wait(timeout=600) == 0, (tmp_path / "slurm.err").read_text()[-3000:]
    joblib = run_cli([*grid, "hydra/launcher=local_parallel", "name=joblib"], cwd=tmp_path)
    assert joblib.returncode == 0, joblib.stderr[-3000:]
    err = (tmp_path / "slurm.err").read_text()
    assert "Bypassing sacct error" not in err and "Traceback" not in err

    slurm_recs, joblib_recs = _records(tmp_path / "slurm"), _records(tmp_path / "joblib")
    assert len(slurm_recs) == 6 and slurm_recs.keys() == joblib_recs.keys()
    nodes = set(subprocess.run(["sinfo", "-h", "-p", "debug", "-o", "%n"], capture_output=True,
                               text=True).stdout.split())
    (array_id,) = _array_ids(tmp_path / "slurm")
    task_ids = set()
    for job, rec in slurm_recs.items():
        other = joblib_recs[job]
        assert rec["status"] == other["status"] == "ok"
        assert rec["job_hash"] == other["job_hash"]
        for name, value in rec["metrics"].items():
            if name not in TIMINGS:
                assert value == other["metrics"][name], (job, name)
        ex = rec["execution"]
        assert ex["launcher"] == "slurm_local" and ex["slurm"]["node"] in nodes
        assert ex["slurm"]["array_job_id"] == array_id and ex["slurm"]["job_id"].isdigit()
        task_ids.add(ex["slurm"]["array_task_id"])
        assert other["execution"]["launcher"] == "local_parallel"
        assert "slurm" not in other["execution"]
    assert task_ids == {str(i) for i in range(6)}

    for table in ["runs.csv", *(p.name for p in (tmp_path / "joblib").glob("table1_*.csv"))]:
        a = pd.read_csv(tmp_path / "slurm" / table, index_col=0)
        b = pd.read_csv(tmp_path / "joblib" / table, index_col=0)
        if table == "runs.csv":
            a, b = (t.drop(columns=list(TIMINGS)).sort_values("job_id").reset_index(drop=True)
                    for t in (a, b))
        else:
            a, b = a.drop(index=list(TIMINGS)), b.drop(index=list(TIMINGS))
        pd.testing.assert_frame_equal(a, b)

    # the report: written once, by the sweep's own process, never by a SLURM job
    wrote = [line for line in (tmp_path / "slurm.out").read_text().splitlines()
             if line.startswith("wrote ")]
    assert wrote and len(wrote) == len(set(wrote))
    assert any(line.endswith("/runs.csv") for line in wrote)
    made = json.loads((tmp_path / "slurm" / ".lfdbench_sweep.json").read_text())
    assert made["report_by"]["pid"] == proc.pid and made["report_by"]["slurm_job_id"] is None
    for log in (tmp_path / "slurm" / ".submitit").glob("*/*_log.*"):
        assert "wrote " not in log.read_text(), log


# -- 2. scancel of one running array task ---------------------------------------------------
def test_scancelled_task_is_recorded_the_others_finish_and_a_rerun_completes_it(toy_plugin,
                                                                                 tmp_path):
    # array task 0 sleeps 25 s in its fit; tasks 1 and 2 are quick
    args = ["-m", SLURM, "method=toy_faulty", "method.mode=hang", "method.hang_s=25,0,0.1",
            *FAST, f"output_root={tmp_path}", "name=cancel"]
    sweep = tmp_path / "cancel"
    proc = _start(args, tmp_path, "a")
    victim = _wait_for(lambda: _task_running(sweep, 0), "array task 0 to start")
    time.sleep(1)  # into its fit
    subprocess.run(["scancel", victim], check=True)
    assert proc.wait(timeout=300) == 0, (tmp_path / "a.err").read_text()[-3000:]
    recs = {r["method"]["params"]["hang_s"]: r for r in _records(sweep).values()}
    assert sorted(recs) == [0.0, 0.1, 25.0]
    assert recs[0.0]["status"] == recs[0.1]["status"] == "ok"
    cancelled = recs[25.0]
    assert cancelled["status"] == "failed" and cancelled["failure_kind"] == "cancelled"
    assert cancelled["error"].startswith("cancelled by SLURM (SIGTERM")
    assert cancelled["execution"]["slurm"]["job_id"]  # the record names the SLURM job
    runs = pd.read_csv(sweep / "runs.csv")
    assert sorted(runs.status) == ["failed", "ok", "ok"]  # the report shows it

    out = run_cli(args, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    again = {r["method"]["params"]["hang_s"]: r for r in _records(sweep).values()}
    assert all(r["status"] == "ok" for r in again.values())
    assert again[25.0]["started"] != cancelled["started"]  # redone
    for quick in (0.0, 0.1):  # reused, not redone
        assert again[quick]["started"] == recs[quick]["started"]


# -- 3. SLURM's time limit ------------------------------------------------------------------
def test_slurm_time_limit_is_recorded_as_timeout(toy_plugin, tmp_path):
    """A 2-minute SLURM limit on a job that sleeps 5 minutes, lfdbench's own limit far off.

    ``warned``: submitit's USR2, signal_delay_s (30 s) before the limit; ``term``: no USR2
    (the signal replaced by SIGURG, ignored), so SLURM's SIGTERM at the limit. The limit
    leaves the job 90 s to start before the USR2: a signal that comes while Python is still
    importing (before submitit's handler) ends the job unrecorded (seen with a 1-minute limit
    on a loaded machine).
    """
    base = [SLURM, "method=toy_faulty", "method.mode=hang", "method.hang_s=300",
            "timeout_s=900", "hydra.launcher.timeout_min=2", *FAST, f"output_root={tmp_path}"]
    warned = _start(["-m", *base, "name=warned", "hydra.launcher.signal_delay_s=30"],
                    tmp_path, "warned")
    term = _start(["-m", *base, "name=term",
                   "+hydra.launcher.additional_parameters.signal=URG@5"], tmp_path, "term")
    for proc, tag in ((warned, "warned"), (term, "term")):
        assert proc.wait(timeout=400) == 0, (tmp_path / f"{tag}.err").read_text()[-3000:]
    for tag, signame in (("warned", "USR2"), ("term", "SIGTERM")):
        (rec,) = _records(tmp_path / tag).values()
        assert rec["status"] == "failed" and rec["failure_kind"] == "timeout", rec["error"]
        assert "SLURM's time limit of 00:02:00" in rec["error"] and signame in rec["error"]
        # USR2 comes signal_delay_s (30 s) before the limit or up to a minute earlier; SIGTERM
        # at the limit (120 s; slurmctld checks limits every 30 s); long before the 300 s sleep
        assert rec["timings"]["total_s"] < 200
        assert pd.read_csv(tmp_path / tag / "runs.csv").failure_kind.tolist() == ["timeout"]


# -- 4. the sweep process killed mid-sweep --------------------------------------------------
def test_killed_sweep_process_leaves_its_jobs_running_and_a_rerun_reuses_them(toy_plugin,
                                                                              tmp_path):
    args = ["-m", SLURM, "method=toy_faulty", "method.mode=hang",
            "method.hang_s=4,5,6,7,8,9", *FAST, f"output_root={tmp_path}", "name=killed"]
    sweep = tmp_path / "killed"
    proc = _start(args, tmp_path, "a")
    _wait_for(lambda: list(sweep.glob("*/run.json")), "a first finished job")
    os.kill(proc.pid, signal.SIGKILL)  # the login node's sweep process, alone
    proc.wait(timeout=30)
    first = _records(sweep)
    assert 1 <= len(first) < 6, "the sweep ended before it was killed: nothing tested"
    (array_id,) = _array_ids(sweep)
    _wait_for(lambda: not _in_queue(array_id), "the submitted jobs to finish", 300)
    done = _records(sweep)
    assert len(done) == 6 and all(r["status"] == "ok" for r in done.values())
    assert not (sweep / "runs.csv").exists()  # the killed sweep made no report

    out = run_cli(args, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    final = _records(sweep)
    # no fit done twice: every record is the one the first sweep's jobs wrote
    assert {k: r["started"] for k, r in final.items()} == {k: r["started"] for k, r in done.items()}
    # and nothing submitted again: the launcher reuses the records without asking SLURM
    assert _array_ids(sweep) == {array_id}
    assert "0 job(s) submitted to SLURM, 6 reused from their records" in out.stdout
    assert out.stdout.count(", reused") == 6
    assert len(pd.read_csv(sweep / "runs.csv")) == 6


# -- 5. a job cancelled before it starts: no result, the sweep goes on ---------------------
def test_job_cancelled_while_pending_leaves_no_record_and_only_it_is_resubmitted(toy_plugin,
                                                                                 tmp_path):
    # one array task at a time: task 0 sleeps 8 s, so tasks 1 and 2 wait in the queue
    args = ["-m", SLURM, "method=toy_faulty", "method.mode=hang", "method.hang_s=8,0,0.1",
            "hydra.launcher.array_parallelism=1", *FAST, f"output_root={tmp_path}",
            "name=pending"]
    sweep = tmp_path / "pending"
    proc = _start(args, tmp_path, "a")
    _wait_for(lambda: _task_running(sweep, 0), "array task 0 to start")
    (array_id,) = _array_ids(sweep) or [None]
    pending = [line.split()[0] for line in _in_queue(array_id) if line.endswith("PENDING")]
    victim = f"{array_id}_2"
    assert victim in pending or f"{array_id}_[1-2%1]" in pending, _in_queue(array_id)
    subprocess.run(["scancel", victim], check=True)
    code = proc.wait(timeout=300)
    err = (tmp_path / "a.err").read_text()
    assert code == 7, err[-3000:]  # UnfinishedJobsError: the sweep ran to its end, then said so
    assert "Traceback" not in err and "UncompletedJobError" not in err
    assert "1 job(s) of this sweep ended without a result and have no record" in err
    assert f"SLURM job {victim} ended" in err and "without a result" in err
    recs = {r["method"]["params"]["hang_s"]: r for r in _records(sweep).values()}
    assert sorted(recs) == [0.0, 8.0] and all(r["status"] == "ok" for r in recs.values())
    assert len(pd.read_csv(sweep / "runs.csv")) == 2  # the report of what there is, written

    def submitted_folders():
        return {p.name for p in (sweep / ".submitit").iterdir() if p.is_dir()}

    submitted = submitted_folders()
    out = run_cli(args, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "1 job(s) submitted to SLURM, 2 reused from their records" in out.stdout
    # one SLURM job (submitit sends a batch of one as a plain job, not an array)
    (new_job,) = submitted_folders() - submitted
    assert new_job.isdigit()
    again = {r["method"]["params"]["hang_s"]: r for r in _records(sweep).values()}
    assert sorted(again) == [0.0, 0.1, 8.0] and all(r["status"] == "ok" for r in again.values())
    for kept in (0.0, 8.0):
        assert again[kept]["started"] == recs[kept]["started"]
    assert again[0.1]["execution"]["slurm"]["job_id"] == new_job
