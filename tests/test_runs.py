"""End-to-end runs and sweeps through the ``lfdbench`` command."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from lfdbench.records import read_run_record

from conftest import FAST_TASK, run_cli


def _records(folder: Path) -> dict[str, dict]:
    return {p.parent.name: read_run_record(p) for p in folder.glob("*/run.json")}


def test_sweep_with_failing_jobs_still_makes_the_full_table(toy_plugin, tmp_path):
    args = ["-m", "method=toy_faulty", "method.mode=ok,raise,nanfield,fitfailed",
            f"output_root={tmp_path}", "name=sw", *FAST_TASK]
    out = run_cli(args, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    recs = _records(tmp_path / "sw")
    kinds = sorted((r["method"]["params"]["mode"], r["status"], r["failure_kind"] or "") for r in recs.values())
    assert kinds == [("fitfailed", "failed", "fit_failed:infeasible"),
                     ("nanfield", "failed", "fit_failed:nonfinite_model"),
                     ("ok", "ok", ""),
                     ("raise", "failed", "exception")]
    assert "[4 of 4]" in out.stdout
    table = (tmp_path / "sw" / "table1_lasa_Angle-v2.md").read_text()
    assert table.count("failed: ") == 3 and "deliberate failure in fit" in table
    runs = pd.read_csv(tmp_path / "sw" / "runs.csv")
    assert len(runs) == 4 and (runs.status == "failed").sum() == 3

    # A rerun, even with the grid reordered, reuses every finished job.
    before = {k: (tmp_path / "sw" / k / "run.json").stat().st_mtime_ns for k in recs}
    out2 = run_cli(["-m", "method=toy_faulty", "method.mode=fitfailed,nanfield,raise,ok",
                    f"output_root={tmp_path}", "name=sw", *FAST_TASK], cwd=tmp_path)
    assert out2.returncode == 0 and out2.stdout.count("reused") == 4
    after = {k: (tmp_path / "sw" / k / "run.json").stat().st_mtime_ns for k in recs}
    assert before == after

    # force=true reruns them
    out3 = run_cli(["-m", "method=toy_faulty", "method.mode=ok", "force=true",
                    f"output_root={tmp_path}", "name=sw", *FAST_TASK], cwd=tmp_path)
    assert out3.returncode == 0 and "reused" not in out3.stdout


def test_killed_sweep_finishes_only_the_missing_jobs(toy_plugin, tmp_path):
    args = [sys.executable, "-m", "lfdbench.cli", "-m", "method=toy_faulty",
            "method.rate=1.0,1.5,2.0,2.5", f"output_root={tmp_path}", "name=kill", *FAST_TASK]
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, env=os.environ.copy())
    sweep = tmp_path / "kill"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(sweep.glob("*/run.json"))) < 1:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {p.parent.name: p.read_bytes() for p in sweep.glob("*/run.json")}
    assert 1 <= len(first) < 4
    out = run_cli(args[3:], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    recs = _records(sweep)
    assert len(recs) == 4 and all(r["status"] == "ok" for r in recs.values())
    for name, raw in first.items():
        assert (sweep / name / "run.json").read_bytes() == raw
    assert out.stdout.count("reused") == len(first)
    assert not list(sweep.rglob("*.tmp"))
    assert len(pd.read_csv(sweep / "runs.csv")) == 4


def test_corrupt_record_is_redone(toy_plugin, tmp_path):
    args = ["method=toy_faulty", f"output_root={tmp_path}", "name=c", *FAST_TASK]
    assert run_cli(args, cwd=tmp_path).returncode == 0
    (path,) = list((tmp_path / "c").glob("*/run.json"))
    path.write_text(path.read_text()[:200])  # truncated
    out = run_cli(args, cwd=tmp_path)
    assert out.returncode == 0 and "reused" not in out.stdout
    assert read_run_record(path)["status"] == "ok"


def test_timeout_and_crash_are_recorded(toy_plugin, tmp_path):
    out = run_cli(["-m", "method=toy_faulty", "method.mode=hang,crash", "method.hang_s=60",
                   "timeout_s=3", f"output_root={tmp_path}", "name=t", *FAST_TASK], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    recs = {r["method"]["params"]["mode"]: r for r in _records(tmp_path / "t").values()}
    assert recs["hang"]["failure_kind"] == "timeout" and "time limit of 3 s" in recs["hang"]["error"]
    assert recs["crash"]["failure_kind"] == "crashed" and "signal 9" in recs["crash"]["error"]


def test_single_run_errors_are_one_clear_line(toy_plugin, tmp_path):
    out = run_cli(["method=toy_faulty", "task.shape=Angel", f"output_root={tmp_path}"], cwd=tmp_path)
    assert out.returncode == 2
    # checked before the job starts (issue #12): the line is on stderr and no folder is made
    assert "got 'Angel'; did you mean 'Angle'?" in out.stderr
    assert "Traceback" not in out.stdout + out.stderr
    out = run_cli(["method=toy_faulty", "method.rate=fast", f"output_root={tmp_path}"], cwd=tmp_path)
    assert out.returncode == 2 and "method.rate must be a number" in out.stderr
    assert not list(tmp_path.glob("*/*/run.json"))
    out = run_cli(["method=does_not_exist"], cwd=tmp_path)
    assert out.returncode != 0 and "Could not find 'method/does_not_exist'" in out.stderr


def test_run_record_contents(toy_plugin, tmp_path):
    out = run_cli(["method=toy_linear", f"output_root={tmp_path}", "name=r", "seed=7",
                   "task.horizon_factor=3"], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    (job,) = list((tmp_path / "r").iterdir())
    rec = read_run_record(job / "run.json")
    assert rec["task"]["id"] == "lasa/Angle-v2" and rec["task"]["version"] == 2
    assert len(rec["task"]["fingerprint"]["sha256"]) == 64
    assert rec["seed"] == 7 and rec["status"] == "ok"
    assert rec["integrator"]["method"] == "RK45"
    assert rec["environment"]["packages"]["numpy"]
    assert "commit" in rec["environment"]["git"]
    assert rec["method"]["choices"] and rec["method"]["source"].startswith("entry point")
    assert set(rec["metrics"]) >= {"TrainingTime", "GridDTWD", "NumberReachedGoal"}
    import numpy as np
    from lfdbench import load_model

    arrays = np.load(job / "rollouts.npz")
    assert "grid/starts" in arrays.files and "repro/demo7/x" in arrays.files
    model = load_model(job / "model.pkl")
    assert model.predict(np.zeros((3, 2))).shape == (3, 2)
    assert (job / "grid_rollouts.png").is_file()


def test_joblib_launcher_runs_jobs_in_parallel_workers(toy_plugin, tmp_path):
    out = run_cli(["-m", "hydra/launcher=local_parallel", "method=toy_faulty",
                   "method.rate=1.0,2.0", f"output_root={tmp_path}", "name=j", *FAST_TASK],
                  cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    recs = _records(tmp_path / "j")
    assert len(recs) == 2 and all(r["status"] == "ok" for r in recs.values())
    assert (tmp_path / "j" / "table1_lasa_Angle-v2.md").is_file()


@pytest.mark.slow
def test_submitit_local_executor(toy_plugin, tmp_path):
    out = run_cli(["-m", "hydra/launcher=submitit_local_exec", "method=toy_faulty",
                   f"output_root={tmp_path}", "name=s", *FAST_TASK], cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    recs = _records(tmp_path / "s")
    assert len(recs) == 1 and next(iter(recs.values()))["status"] == "ok"
