"""Determinism: the same config and seed give the same numbers, and the seed is recorded.

Each job is run twice, into two output roots, and the two ``run.json`` files
are compared: every metric except the timings (TrainingTime, IntegrationSpeed)
must be equal bit for bit, and so must the saved rollouts.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lfdbench import runner
from lfdbench.records import read_run_record

from conftest import FAST_TASK
from fault_census import _census_plugin, run_cli_many  # noqa: F401

TIMINGS = ("TrainingTime", "IntegrationSpeed")
LASA_FAST = {"name": "lasa", "shape": "Angle", "horizon_factor": 3, "grid_per_axis": 2}


def _metrics(rec: dict) -> dict:
    return {k: v for k, v in rec["metrics"].items() if k not in TIMINGS}


def _without_timings(obj):
    """``details`` without the wall-clock entries."""
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k != "seconds"}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def _assert_same_run(a: dict, b: dict, dir_a: Path, dir_b: Path):
    assert a["status"] == b["status"] == "ok", (a["error"], b["error"])
    assert a["job_id"] == b["job_id"] and a["job_hash"] == b["job_hash"]
    assert _metrics(a) == _metrics(b)  # exact: JSON numbers round-trip floats bit for bit
    assert set(_metrics(a)) and all(v is not None for k, v in _metrics(a).items()
                                    if k not in ("DurationToGoal", "GridDuration"))
    assert _without_timings(a["details"]) == _without_timings(b["details"])
    with np.load(dir_a / "rollouts.npz") as ra, np.load(dir_b / "rollouts.npz") as rb:
        assert ra.files == rb.files
        for key in ra.files:
            assert np.array_equal(ra[key], rb[key]), key


def test_same_config_and_seed_give_identical_metrics_through_the_command(toy_plugin, tmp_path):
    roots = [tmp_path / "a", tmp_path / "b"]
    runs = run_cli_many([["method=toy_linear", "seed=7", f"output_root={root}", "name=det",
                          *FAST_TASK, "task.grid_per_axis=2"] for root in roots],
                        cwd=tmp_path, parallel=2)
    for out in runs:
        assert out.returncode == 0, out.stderr[-2000:]
    (dir_a,), (dir_b,) = [list((root / "det").iterdir()) for root in roots]
    a, b = read_run_record(dir_a / "run.json"), read_run_record(dir_b / "run.json")
    _assert_same_run(a, b, dir_a, dir_b)
    assert a["seed"] == b["seed"] == 7 and a["config"]["seed"] == 7
    assert dir_a.name == dir_b.name  # the folder name is the job id, the same in both roots


RUN_JOB = ("import json, sys; from lfdbench import runner; "
           "runner.run_job(json.loads(sys.argv[1]), sys.argv[2])")


def _run_twice(cfg: dict, dirs: list[Path]) -> list[dict]:
    """Run one job into two folders at once, each in a fresh Python process.

    Not forked from the test process: after in-process fits (OpenMP, SCS's
    OpenBLAS) a forked child can deadlock, which is not what is tested here.
    """
    procs = [subprocess.Popen([sys.executable, "-c", RUN_JOB, json.dumps(cfg), str(d)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for d in dirs]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    return [read_run_record(d / "run.json") for d in dirs]


@pytest.mark.parametrize("method", ["seds", "cvfp"])
def test_seeded_and_solver_methods_repeat_bit_for_bit(tmp_path, method):
    """SEDS (random GMM initialisation, seeded) and CVF-P (Clarabel interior point)."""
    pytest.importorskip("lfdbench.methods." + {"seds": "gmr", "cvfp": "polyfield"}[method])
    cfg = {"method": {"name": method}, "task": dict(LASA_FAST), "seed": 3,
           "integrator": {"method": "RK45", "rtol": 1e-6, "atol": 1e-6, "windows": 30},
           "timeout_s": 600, "figures": False}
    dirs = [tmp_path / "a" / "job", tmp_path / "b" / "job"]
    a, b = _run_twice(cfg, dirs)
    _assert_same_run(a, b, *dirs)
    assert a["seed"] == 3 and a["method"]["params"] == b["method"]["params"]
    if "seed" in a["method"]["params"]:  # unset, the method's seed is the job's, and recorded
        assert a["method"]["params"]["seed"] == b["method"]["params"]["seed"] == 3
    solve_a = (a["method"]["fit_info"]["main"] or {}).get("solve") or {}
    solve_b = (b["method"]["fit_info"]["main"] or {}).get("solve") or {}
    if method == "cvfp":
        assert solve_a["status"] == "optimal" and solve_a["iterations"] > 0
        assert a["certificate"] == b["certificate"] == {"main": True}
    for key in ("status", "iterations", "objective"):
        assert solve_a.get(key) == solve_b.get(key), key


def test_the_seed_is_part_of_the_job_identity():
    cfg = {"method": {"name": "vfp"}, "task": dict(LASA_FAST), "seed": 0}
    assert runner.job_hash(cfg) != runner.job_hash({**cfg, "seed": 1})
    assert runner.job_hash(cfg) == runner.job_hash({**cfg, "timeout_s": 5, "force": True})
