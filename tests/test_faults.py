"""Fault tolerance, tested: killed sweeps, corrupt records, full disks, solver and numeric faults.

Every fault here is injected on purpose and counted by ``fault_census``; a
fault counts as survived only if the checks after it pass.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lfdbench import EvalResult, Interval, MetricSpec, Task, records, runner
from lfdbench.checks import synthetic_demos
from lfdbench.errors import OutputError
from lfdbench.records import CorruptRecordError, atomic_write_json, read_run_record

from conftest import FAST_TASK, run_cli
from fault_census import (_census_plugin, census, process_children, register_plugins,  # noqa: F401
                          run_cli_many, session_processes)

#: FAST_TASK with a 2 x 2 grid: these tests are about faults, not about the grid metrics
FAST = [*FAST_TASK, "task.grid_per_axis=2"]
PARALLEL = "hydra/launcher=local_parallel"
LASA_FAST = {"name": "lasa", "shape": "Angle", "horizon_factor": 3, "grid_per_axis": 2}
INTEGRATOR = {"method": "RK45", "rtol": 1e-6, "atol": 1e-6, "windows": 30}


# -- a tiny task for in-process runner tests ---------------------------------------------------
class TinyTask(Task):
    """Three synthetic 2-D spirals; the evaluation is one batch of rollouts (milliseconds)."""

    name = "tiny"
    version = 1
    metrics = (MetricSpec("FinalDistance", unit="mm"), MetricSpec("TrainingTime", unit="s"))
    param_constraints = {"n_steps": Interval(int, 2, None)}

    def __init__(self, n_steps=100):
        self.n_steps = n_steps

    @property
    def n_dims(self) -> int:
        return 2

    def load(self):
        self.demos_ = synthetic_demos(n_steps=self.n_steps)
        return self

    def fit_sets(self):
        return {"main": list(self.demos_)}

    def evaluate(self, models, *, integrator=None, seed=0):
        starts = np.vstack([d.x[0] for d in self.demos_])
        trajs = models["main"].rollout(starts, self.demos_[0].t, goal_radius=1.0, bound=1e4,
                                       integrator=integrator)
        final = [float(np.linalg.norm(tr.x[-1])) for tr in trajs]
        return EvalResult(metrics={"FinalDistance": float(np.mean(final))},
                          arrays={"starts": starts},
                          details={"status": [tr.status for tr in trajs]})


@pytest.fixture
def tiny(toy_plugin, monkeypatch):
    """The tiny task registered, the toy plugin installed; returns a job-config maker."""
    register_plugins(monkeypatch, "task", {"tiny": TinyTask})

    def job(**overrides) -> dict:
        cfg = {"method": {"name": "toy_linear", "ridge": 0.0},
               "task": {"name": "tiny", "n_steps": 100},
               "seed": 0, "integrator": dict(INTEGRATOR), "timeout_s": 0, "figures": False}
        cfg.update(overrides)
        return cfg

    return job


def _records(folder: Path) -> dict[str, dict]:
    return {p.parent.name: read_run_record(p) for p in folder.glob("*/run.json")}


def _raw_records(folder: Path) -> dict[str, bytes]:
    return {p.parent.name: p.read_bytes() for p in folder.glob("*/run.json")}


def _wait_for(condition, what: str, timeout: float = 180.0):
    """Poll until ``condition()`` is true (a generous safety limit, not a speed check)."""
    deadline = time.time() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.time() > deadline:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.05)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _workers_mid_job(sweep_pid: int) -> list[int]:
    """The sweep's joblib (loky) workers that are running a job: they have a forked child."""
    return [w for w in process_children(sweep_pid)
            if "LokyProcess" in _cmdline(w) and process_children(w)]


def _start_sweep(args: list[str], cwd: Path, tag: str) -> subprocess.Popen:
    out = open(cwd / f"{tag}.out", "w")
    err = open(cwd / f"{tag}.err", "w")
    return subprocess.Popen([sys.executable, "-m", "lfdbench.cli", *args], cwd=cwd, stdout=out,
                            stderr=err, start_new_session=True, env=os.environ.copy())


# -- 1. killed sweeps --------------------------------------------------------------------------
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_parallel_sweep_killed_twice_then_finished(toy_plugin, tmp_path):
    """SIGKILL one joblib worker mid-job, then the whole process group; a rerun finishes."""
    n_jobs = 6
    args = ["-m", PARALLEL, "method=toy_faulty", "method.rate=1.0,1.5,2.0,2.5,3.0,3.5",
            f"output_root={tmp_path}", "name=kill", *FAST]
    sweep = tmp_path / "kill"
    n_records = lambda: len(list(sweep.glob("*/run.json")))  # noqa: E731

    with census.fault("SIGKILL one joblib worker mid-job"):
        proc = _start_sweep(args, tmp_path, "a")
        victim = _wait_for(lambda: n_records() >= 1 and _workers_mid_job(proc.pid),
                           "a finished job and a worker mid-job")[0]
        os.kill(victim, signal.SIGKILL)
        assert proc.wait(timeout=120) == 1
        err = (tmp_path / "a.err").read_text()
        assert "a worker process of the parallel launcher died" in err
        assert "run the same command again" in err and "Traceback" not in err
        # the killed worker's job and the other worker's job die too: none writes later
        _wait_for(lambda: not session_processes(proc.pid), "the sweep's processes to end", 30)
        first = _raw_records(sweep)
        assert 1 <= len(first) < n_jobs
        assert all(read_run_record(sweep / k / "run.json")["status"] == "ok" for k in first)

    with census.fault("SIGKILL a joblib sweep's whole process group mid-job"):
        proc = _start_sweep(args, tmp_path, "b")
        _wait_for(lambda: n_records() > len(first) and _workers_mid_job(proc.pid),
                  "a new finished job and a worker mid-job")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        _wait_for(lambda: not session_processes(proc.pid), "the process group to end", 30)
        second = _raw_records(sweep)
        kept = sum(second.get(k) == v for k, v in first.items())
        census.records(expected=len(first), found=kept)
        assert kept == len(first)  # finished jobs were reused, not redone
        assert len(second) > len(first)
        for k in second:  # every run.json on disk is whole
            read_run_record(sweep / k / "run.json")

    out = run_cli(args, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    final = _raw_records(sweep)
    kept = sum(final.get(k) == v for k, v in second.items())
    census.records(expected=len(second), found=kept)
    assert kept == len(second)
    recs = _records(sweep)
    census.records(expected=n_jobs, found=sum(r["status"] == "ok" for r in recs.values()))
    assert len(recs) == n_jobs and all(r["status"] == "ok" for r in recs.values())
    assert sorted(r["method"]["params"]["rate"] for r in recs.values()) == \
        [1.0, 1.5, 2.0, 2.5, 3.0, 3.5]
    assert not list(sweep.rglob("*.tmp")), "a temporary file was left behind"
    runs = pd.read_csv(sweep / "runs.csv")
    assert len(runs) == n_jobs and runs.job_id.is_unique
    header = (sweep / "table1_lasa_Angle-v2.md").read_text().split("\n| metric |", 1)[1]
    header = header.splitlines()[0]
    assert header.count("toy_faulty (rate=") == n_jobs  # every job once in the table


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_job_process_dies_with_a_killed_sweep_and_writes_nothing_later(toy_plugin, tmp_path):
    """SIGKILL only the command's process: its job process must not live on and write later."""
    args = ["method=toy_faulty", "method.mode=hang", "method.hang_s=60", "timeout_s=300",
            f"output_root={tmp_path}", "name=orphan", *FAST]
    with census.fault("SIGKILL the command's process alone (not its group) mid-job"):
        proc = _start_sweep(args, tmp_path, "o")
        (job,) = _wait_for(lambda: process_children(proc.pid), "the forked job process")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        # the job sleeps 60 s; it must be gone long before (PR_SET_PDEATHSIG)
        _wait_for(lambda: not Path(f"/proc/{job}").exists() or
                  Path(f"/proc/{job}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z",
                  "the orphaned job process to end", 20)
        assert not list((tmp_path / "orphan").glob("*/run.json"))


def test_stale_temporary_files_are_removed_when_a_job_is_redone(tiny, tmp_path):
    job_dir = tmp_path / "job"
    job_dir.mkdir()
    stale = job_dir / ".model.pkl.k1ll3d.tmp"  # as a job killed while writing leaves it
    stale.write_bytes(b"half a pickle")
    with census.fault("temporary file left by a killed job"):
        assert runner.run_job(tiny(), job_dir)["status"] == "ok"
        assert not stale.exists() and not list(job_dir.glob(".*.tmp"))


# -- 2. corrupt, truncated and incomplete records ----------------------------------------------
def _edit(change):
    """A corruption that keeps the file valid JSON but changes the record."""
    return lambda text: json.dumps(change(json.loads(text))).encode()


CORRUPTIONS = {
    "truncated in half": lambda text: text[:len(text) // 2].encode(),
    "truncated before the last brace": lambda text: text.rstrip()[:-1].encode(),
    "empty file": lambda text: b"",
    "binary garbage": lambda text: b"\xff\xfe\x00garbage\x81",
    "JSON null": lambda text: b"null",
    "JSON list": lambda text: b"[1, 2, 3]",
    "no metrics": _edit(lambda r: {k: v for k, v in r.items() if k != "metrics"}),
    "no complete flag": _edit(lambda r: {k: v for k, v in r.items() if k != "complete"}),
    "complete is false": _edit(lambda r: {**r, "complete": False}),
    "older schema": _edit(lambda r: {**r, "schema": "lfdbench-run-0"}),
    "status running": _edit(lambda r: {**r, "status": "running"}),
    "method is a string": _edit(lambda r: {**r, "method": "toy_linear"}),
    "metrics is a list": _edit(lambda r: {**r, "metrics": [1.0, 2.0]}),
    "task has no name": _edit(lambda r: {**r, "task": {"params": {}}}),
}


@pytest.mark.parametrize("kind", list(CORRUPTIONS))
def test_corrupt_or_incomplete_record_is_detected_and_redone(tiny, tmp_path, kind):
    job_dir = tmp_path / "job"
    good = runner.run_job(tiny(), job_dir)
    assert good["status"] == "ok"
    path = job_dir / "run.json"
    with census.fault(f"run.json: {kind}"):
        path.write_bytes(CORRUPTIONS[kind](path.read_text()))
        with pytest.raises(CorruptRecordError, match="run.json"):
            read_run_record(path)
        assert runner.finished_record(job_dir) is None
        redone = runner.run_job(tiny(), job_dir)
        assert redone["status"] == "ok" and not redone.get("_reused")
        assert read_run_record(path)["metrics"]["FinalDistance"] == good["metrics"]["FinalDistance"]


def test_record_of_another_job_is_not_reused(tiny, tmp_path):
    runner.run_job(tiny(), tmp_path / "a")
    other = runner.run_job(tiny(seed=1), tmp_path / "b")
    with census.fault("run.json of another job copied in"):
        (tmp_path / "a" / "run.json").write_bytes((tmp_path / "b" / "run.json").read_bytes())
        rec = runner.run_job(tiny(), tmp_path / "a")
        assert not rec.get("_reused") and rec["seed"] == 0 and rec["job_hash"] != other["job_hash"]


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_truncation_of_a_record_is_detected(tmp_path, data):
    rec = {"schema": records.RUN_SCHEMA, "job_id": "m__t__0123456789", "status": "ok",
           "method": {"name": "m", "params": {"degree": 3}}, "task": {"name": "t", "params": {}},
           "metrics": {"A": 1.5, "B": "inf", "C": None, "D": "3/7"}, "complete": True}
    text = json.dumps(rec, indent=2) + "\n"
    cut = data.draw(st.integers(0, len(text.rstrip()) - 1), label="cut")
    path = tmp_path / "run.json"
    path.write_text(text[:cut])
    census.bad_input("truncated run.json")
    with pytest.raises(CorruptRecordError):
        read_run_record(path)
    dropped = data.draw(st.sets(st.sampled_from(records.REQUIRED_KEYS), min_size=1), label="drop")
    path.write_text(json.dumps({k: v for k, v in rec.items() if k not in dropped}))
    census.bad_input("run.json without required keys")
    with pytest.raises(CorruptRecordError, match="lacks"):
        read_run_record(path)


# -- 3. full disk, unwritable output folder ----------------------------------------------------
def _enospc(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class _FillsUp:
    """A file whose write stores half the bytes, then fails as a full disk does."""

    def __init__(self, fh):
        self._fh = fh

    def write(self, data):
        self._fh.write(data[:len(data) // 2])
        self._fh.flush()
        _enospc()

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()


@pytest.mark.parametrize("where", ["fsync", "write"])
def test_full_disk_gives_one_clear_error_and_keeps_the_old_file(tmp_path, monkeypatch, where):
    target = tmp_path / "run.json"
    atomic_write_json(target, {"old": True})
    before = target.read_bytes()
    with census.fault(f"disk full during {where}"):
        if where == "fsync":
            monkeypatch.setattr(records.os, "fsync", _enospc)
        else:
            real_fdopen = os.fdopen
            monkeypatch.setattr(records.os, "fdopen",
                                lambda *a, **k: _FillsUp(real_fdopen(*a, **k)))
        with pytest.raises(OutputError, match="disk is full") as info:
            atomic_write_json(target, {"new": list(range(1000))})
        monkeypatch.undo()
        assert str(target) in str(info.value) and info.value.exit_code == 6
        assert target.read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]  # no temporary file


@pytest.mark.parametrize("timeout_s", [0, 60])
def test_full_disk_during_a_job_stops_it_clearly_and_a_rerun_completes(tiny, tmp_path,
                                                                       monkeypatch, timeout_s):
    job_dir = tmp_path / "job"
    with census.fault(f"disk full during a job (timeout_s={timeout_s})"):
        with monkeypatch.context() as m:
            m.setattr(records.os, "fsync", _enospc)
            with pytest.raises(OutputError, match="disk is full"):
                runner.run_job(tiny(timeout_s=timeout_s), job_dir)
        assert not (job_dir / "run.json").exists()  # the job is not marked done
        assert not list(job_dir.glob(".*.tmp"))
        rec = runner.run_job(tiny(timeout_s=timeout_s), job_dir)
        assert rec["status"] == "ok" and not rec.get("_reused")


def test_output_root_under_a_file_gives_one_clear_error(toy_plugin, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    root = f"output_root={blocker / 'sub'}"
    commands = [["method=toy_linear", root, *FAST],
                ["-m", "method=toy_linear", root, *FAST],
                ["-m", PARALLEL, "method=toy_linear", root, *FAST]]
    with census.fault("output folder below a regular file (single, sweep, joblib sweep)"):
        for out in run_cli_many(commands, cwd=tmp_path):
            assert out.returncode == 6, (out.args, out.stderr[-2000:])
            assert "Traceback" not in out.stdout + out.stderr
            errors = [ln for ln in out.stderr.splitlines() if ln.strip()]
            assert len(errors) == 1 and errors[0].startswith("lfdbench: error: cannot write")
            assert str(blocker) in errors[0] and "is a file, not a folder" in errors[0]
        assert blocker.read_text() == "not a folder"


# -- 4. hung, crashing, diverging and NaN jobs under the joblib launcher -------------------------
def test_joblib_sweep_records_timeout_crash_divergence_and_nan(toy_plugin, tmp_path):
    with census.fault("hung job (joblib)"), census.fault("job process crashes (joblib)"), \
            census.fault("rollouts blow up"), census.fault("NaN in the fitted model"):
        out = run_cli(["-m", PARALLEL, "method=toy_faulty",
                       "method.mode=hang,crash,diverge,nanfield",
                       "method.hang_s=120", "timeout_s=15", f"output_root={tmp_path}", "name=f",
                       *FAST], cwd=tmp_path)
        assert out.returncode == 0, out.stderr[-3000:]
        recs = {r["method"]["params"]["mode"]: r for r in _records(tmp_path / "f").values()}
        census.records(expected=4, found=len(recs))
        assert sorted(recs) == ["crash", "diverge", "hang", "nanfield"]

        hang = recs["hang"]
        assert hang["status"] == "failed" and hang["failure_kind"] == "timeout"
        assert "time limit of 15 s" in hang["error"]
        crash = recs["crash"]
        assert crash["failure_kind"] == "crashed" and "signal 9" in crash["error"]

        # a diverging field is stopped and marked; the run ends normally with its numbers
        div = recs["diverge"]
        assert div["status"] == "ok"
        statuses = ([v["status"] for v in div["details"]["reproduction"].values()]
                    + [v["status"] for v in div["details"]["long"].values()]
                    + [g["status"] for g in div["details"]["grid"]])
        assert statuses and set(statuses) == {"diverged"}
        assert div["metrics"]["NumberReachedGoal"] == "0/7"
        assert div["metrics"]["GridFractionReachedGoal"] == 0.0
        assert "diverged" in div["metric_notes"]["TrainingTrajectoryError"]

        # NaN in the model is caught before any metric is computed
        nan = recs["nanfield"]
        assert nan["failure_kind"] == "fit_failed:nonfinite_model"
        assert "metrics were not computed" in nan["error"] and nan["metrics"] == {}

        # one table holds all four jobs (records written for a timeout or crash carry the task id)
        assert sorted(p.name for p in (tmp_path / "f").glob("table1_*.md")) == \
            ["table1_lasa_Angle-v2.md"]
        table = (tmp_path / "f" / "table1_lasa_Angle-v2.md").read_text()
        # row labels carry the metric's units ("TrainingTrajectoryError (mm)")
        rows = {ln.split("|")[1].strip().split(" (")[0]: [c.strip() for c in ln.split("|")[2:-1]]
                for ln in table.splitlines() if ln.startswith("| ")}
        columns = rows["metric"]
        cell = lambda metric, mode: rows[metric][columns.index(f"toy_faulty (mode={mode})")]  # noqa
        assert cell("NumberReachedGoal", "diverge") == "0/7"
        assert cell("Status", "hang") == "failed: timeout"
        assert cell("Status", "crash") == "failed: crashed"
        assert cell("Status", "nanfield") == "failed: fit_failed:nonfinite_model"
        assert cell("TrainingTrajectoryError", "nanfield") == "failed"
        assert "stopped (diverged)" in table  # the note under the table


# -- 5. solver faults (CVF-P) ------------------------------------------------------------------
SOLVER_FAULTS = {
    # f = const (degree 0, no equilibrium) has J = 0: -J - tau I >= 0 is infeasible for tau > 0
    "infeasible program": ({"degree": 0, "goal_equilibrium": False}, "fit_failed:infeasible",
                           ["CLARABEL", "'infeasible'"]),
    "solver not installed": ({"solver": "MOSEK"}, "invalid_config",
                             ["'MOSEK' is not an installed", "CLARABEL"]),
    "inaccurate solution": ({"solver": "SCS", "solver_options": {"max_iters": 5}},
                            "fit_failed:solver_inaccurate",
                            ["SCS", "optimal_inaccurate", "5 iterations"]),
    "solver time limit": ({"solver_options": {"time_limit": 1e-3}}, "fit_failed:solver_limit",
                          ["CLARABEL", "user_limit", "MaxTime"]),
    "solver iteration limit": ({"solver_options": {"max_iter": 2}}, "fit_failed:solver_limit",
                               ["CLARABEL", "MaxIterations"]),
}


@pytest.mark.parametrize("fault", list(SOLVER_FAULTS))
def test_solver_faults_are_recorded_failures(tmp_path, fault):
    pytest.importorskip("lfdbench.methods.polyfield")
    params, kind, fragments = SOLVER_FAULTS[fault]
    if fault == "solver not installed":
        import cvxpy

        if "MOSEK" in cvxpy.installed_solvers():
            pytest.skip("MOSEK is installed here")
    cfg = {"method": {"name": "cvfp", **params}, "task": dict(LASA_FAST), "seed": 0,
           "integrator": dict(INTEGRATOR), "timeout_s": 0, "figures": False}
    with census.fault(f"CVF-P: {fault}"):
        rec = runner.run_job(cfg, tmp_path / "job")
        assert rec["status"] == "failed" and rec["failure_kind"] == kind, rec["error"]
        for text in fragments:
            assert text in rec["error"]
        assert rec["metrics"] == {}  # never reported as a result
        if kind.startswith("fit_failed"):
            solve = rec["method"]["fit_info"]["failure"]["solve"]
            assert solve["status"] != "optimal" and solve["solver_status"]
