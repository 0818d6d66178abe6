"""Reliability holes of issue #13, each attacked again: a real full disk, two runs into one
folder, malformed records and artefacts, job isolation, output names and roots, file modes,
solver pins.

Every fault is counted by ``fault_census`` (a fault counts as survived only if the checks in
its block pass); every bad input too.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lfdbench import EvalResult, Method, Options, records, runner
from lfdbench.checks import _check_predict, synthetic_demos
from lfdbench.errors import OutputError
from lfdbench.records import CorruptRecordError, read_run_record
from lfdbench.report import collect_records, write_report

from conftest import FAST_TASK, REPO, run_cli
from fault_census import _census_plugin, census, register_plugins, run_cli_many  # noqa: F401
from test_faults import INTEGRATOR, TinyTask

FAST = [*FAST_TASK, "task.grid_per_axis=2"]


# -- helpers -----------------------------------------------------------------------------------
class BigTask(TinyTask):
    """TinyTask whose rollouts file is ~1 MB of incompressible numbers."""

    name = "bigtiny"

    def evaluate(self, models, *, integrator=None, seed=0):
        result = super().evaluate(models, integrator=integrator, seed=seed)
        noise = np.random.default_rng(0).random(130_000)  # 1 MB of float64
        return EvalResult(metrics=result.metrics, arrays={**result.arrays, "noise": noise},
                          details=result.details)


class DictMetricTask(TinyTask):
    """A task whose metric is a dict: no table can show it."""

    name = "dictmetric"

    def evaluate(self, models, *, integrator=None, seed=0):
        result = super().evaluate(models, integrator=integrator, seed=seed)
        return EvalResult(metrics={"FinalDistance": {"oops": 1}}, arrays=result.arrays)


class ExitingMethod(Method):
    """Calls sys.exit(0) (or raises KeyboardInterrupt) in fit, as a careless plugin might."""

    name = "exiting"
    version = "1"
    param_constraints = {"how": Options(["exit", "interrupt"])}

    def __init__(self, how="exit"):
        self.how = how

    def fit(self, demos):
        if self.how == "exit":
            sys.exit(0)
        raise KeyboardInterrupt

    def predict(self, X):
        return -np.asarray(X, float)


class OddPredict(Method):
    """predict returns complex, string or wrongly shaped velocities."""

    name = "oddpredict"
    version = "1"
    param_constraints = {"kind": Options(["complex", "string", "shape"])}

    def __init__(self, kind="complex"):
        self.kind = kind

    def fit(self, demos):
        self.a_ = 1.0
        return self

    def predict(self, X):
        V = -np.asarray(X, float)
        if self.kind == "complex":
            return V.astype(complex)
        if self.kind == "string":
            return V.astype(str)
        return V[:, :1]


@pytest.fixture
def tiny(toy_plugin, monkeypatch):
    register_plugins(monkeypatch, "task", {"tiny": TinyTask, "bigtiny": BigTask,
                                           "dictmetric": DictMetricTask})
    register_plugins(monkeypatch, "method", {"exiting": ExitingMethod, "oddpredict": OddPredict})

    def job(**overrides) -> dict:
        cfg = {"method": {"name": "toy_linear", "ridge": 0.0},
               "task": {"name": "tiny", "n_steps": 100},
               "seed": 0, "integrator": dict(INTEGRATOR), "timeout_s": 0, "figures": False}
        cfg.update(overrides)
        return cfg

    return job


def _statvfs_free(folder: Path) -> int:
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


@pytest.fixture
def small_disk(tmp_path):
    """A real 2 MiB tmpfs at tmp_path/disk; ``fill(leave)`` leaves ``leave`` bytes free."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here: {done.stderr.strip()}")
    ballast = mount / "ballast"

    def fill(leave: int):
        ballast.unlink(missing_ok=True)
        size = _statvfs_free(mount) - leave
        with open(ballast, "wb") as fh:
            fh.write(b"\0" * max(size, 0))
        return _statvfs_free(mount)

    def free():
        ballast.unlink(missing_ok=True)

    try:
        yield mount, fill, free
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


# -- 1. a real full disk -----------------------------------------------------------------------
@pytest.mark.parametrize("timeout_s", [0, 60])
def test_real_full_disk_leaves_no_record_and_a_rerun_redoes_the_job(tiny, small_disk, timeout_s):
    mount, fill, free = small_disk
    job_dir = mount / "job"
    with census.fault(f"real full disk (tmpfs): room for run.json, not rollouts.npz "
                      f"(timeout_s={timeout_s})"):
        left = fill(300_000)
        assert left < 1_000_000  # rollouts.npz (~1 MB) cannot fit, run.json (~10 kB) could
        with pytest.raises(OutputError, match="rollouts.npz: the disk is full") as info:
            runner.run_job(tiny(task={"name": "bigtiny"}, timeout_s=timeout_s), job_dir)
        assert info.value.exit_code == 6
        assert not (job_dir / "run.json").exists()  # never recorded as a failed job
        assert not list(job_dir.glob(".*.tmp"))
        # still full: a rerun tries again (no record to reuse) and fails the same clear way
        with pytest.raises(OutputError, match="disk is full"):
            runner.run_job(tiny(task={"name": "bigtiny"}, timeout_s=timeout_s), job_dir)
        free()
        rec = runner.run_job(tiny(task={"name": "bigtiny"}, timeout_s=timeout_s), job_dir)
        assert rec["status"] == "ok" and not rec.get("_reused")
        assert set(rec["artefacts"]) == {"model.pkl", "rollouts.npz"}
        assert runner.finished_record(job_dir) is not None


def test_real_full_disk_sweep_exits_6_and_the_rerun_redoes_exactly_those_jobs(toy_plugin,
                                                                               small_disk):
    mount, fill, free = small_disk
    args = ["-m", "method=toy_faulty", "method.rate=1.0,2.0", f"output_root={mount}",
            "name=full", *FAST]
    sweep = mount / "full"
    with census.fault("real full disk during a sweep (CLI)"):
        fill(200_000)  # room for records, configs and tables; not for a 350 kB rollouts.npz
        out = run_cli(args, cwd=mount.parent)
        assert out.returncode == 6, (out.stdout[-2000:], out.stderr[-2000:])
        assert "Traceback" not in out.stdout + out.stderr
        assert "UserWarning" not in out.stderr
        errors = [ln for ln in out.stderr.splitlines() if ln.startswith("lfdbench: error:")]
        assert len(errors) == 3, out.stderr  # one per job, one for the sweep
        assert all("rollouts.npz: the disk is full" in e for e in errors[:2])
        assert "2 job(s) of this sweep have no record" in errors[2]
        assert not list(sweep.glob("*/run.json"))
        assert "OutputError" not in out.stdout
        free()
        again = run_cli(args, cwd=mount.parent)
        assert again.returncode == 0, again.stderr[-2000:]
        assert again.stdout.count(": ok, ") == 2 and "reused" not in again.stdout
        recs = [read_run_record(p) for p in sweep.glob("*/run.json")]
        census.records(expected=2, found=sum(r["status"] == "ok" for r in recs))
        assert len(recs) == 2 and all(r["status"] == "ok" for r in recs)
        third = run_cli(args, cwd=mount.parent)
        assert third.returncode == 0 and third.stdout.count("ok, reused") == 2


def test_a_record_of_an_output_failure_from_before_is_always_redone(tiny, tmp_path):
    job_dir = tmp_path / "job"
    rec = runner.run_job(tiny(), job_dir)
    with census.fault("old record: failed (OutputError)"):
        old = {**rec, "status": "failed", "failure_kind": "OutputError", "metrics": {},
               "error": f"cannot write {job_dir}/rollouts.npz: the disk is full", "exit_code": 6}
        old.pop("artefacts")
        old.pop("record_format")
        (job_dir / "run.json").write_text(json.dumps(old))
        assert runner.finished_record(job_dir) is not None  # a readable record ...
        redone = runner.run_job(tiny(), job_dir)  # ... that a plain rerun does not reuse
        assert redone["status"] == "ok" and not redone.get("_reused")


# -- 2. two runs into one folder ---------------------------------------------------------------
def test_a_job_held_by_another_run_is_waited_for_and_then_reused(tiny, tmp_path, capsys):
    job_dir = tmp_path / "job"
    job_dir.mkdir()
    with census.fault("second run of a job while the first holds it"):
        result = {}
        with records.job_lock(job_dir):
            worker = threading.Thread(
                target=lambda: result.update(rec=runner.run_job(tiny(), job_dir)))
            worker.start()
            time.sleep(0.5)
            assert worker.is_alive() and not (job_dir / "run.json").exists()  # it waits
            first = runner.execute_job(tiny(), job_dir)  # the holder finishes the job
        worker.join(30)
        assert result["rec"].get("_reused") and result["rec"]["started"] == first["started"]
        assert "is being run by another lfdbench process" in capsys.readouterr().err


def test_stale_temporary_files_are_removed_only_when_their_writer_is_gone(tiny, tmp_path):
    job_dir = tmp_path / "job"
    job_dir.mkdir()
    sleeper = subprocess.Popen(["sleep", "60"])
    dead = subprocess.Popen(["true"])
    dead.wait()
    live_tmp = job_dir / f".model.pkl.{sleeper.pid}.abc123.tmp"
    dead_tmp = job_dir / f".rollouts.npz.{dead.pid}.def456.tmp"
    legacy_tmp = job_dir / ".run.json.k1ll3d.tmp"
    for p in (live_tmp, dead_tmp, legacy_tmp):
        p.write_bytes(b"half")
    try:
        with census.fault("another run's in-flight temporary file in the job folder"):
            assert runner.run_job(tiny(), job_dir)["status"] == "ok"
            assert live_tmp.exists()  # its writer lives: never deleted under it
            assert not dead_tmp.exists() and not legacy_tmp.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_atomic_writes_name_their_writer(tmp_path, monkeypatch):
    seen = []
    real = records.tempfile.mkstemp

    def spy(*a, **k):
        fd, name = real(*a, **k)
        seen.append(name)
        return fd, name

    monkeypatch.setattr(records.tempfile, "mkstemp", spy)
    records.atomic_write_text(tmp_path / "a.txt", "x")
    assert records.temp_writer(seen[0]) == os.getpid()


def test_two_sweeps_over_the_same_jobs_compute_each_job_once(toy_plugin, tmp_path):
    log = tmp_path / "fits.log"
    args = ["-m", "method=toy_faulty", "method.mode=slow", "method.hang_s=1.5",
            "method.rate=1.0,2.0,3.0", f"output_root={tmp_path}", "name=twice", *FAST]
    with census.fault("two sweeps over the same jobs at once"):
        a, b = run_cli_many([args, args], cwd=tmp_path, parallel=2,
                            env={"TOY_FIT_LOG": str(log)})
        assert a.returncode == 0 and b.returncode == 0, (a.stderr[-2000:], b.stderr[-2000:])
        fits = log.read_text().splitlines()
        assert len(fits) == 3, fits  # each job computed once, by one of the two
        recs = [read_run_record(p) for p in (tmp_path / "twice").glob("*/run.json")]
        census.records(expected=3, found=sum(r["status"] == "ok" for r in recs))
        assert len(recs) == 3 and all(r["status"] == "ok" for r in recs)
        assert "OutputError" not in a.stdout + b.stdout
        assert not list((tmp_path / "twice").rglob("*.tmp"))
        manifest = json.loads((tmp_path / "twice" / ".lfdbench_sweep.json").read_text())
        entries = [manifest] + manifest.get("earlier", [])
        assert sum("wall_s" in e for e in entries) == 2, manifest  # both sweeps' wall times


# -- 3. malformed records and artefacts --------------------------------------------------------
def _edit(change):
    return lambda text: json.dumps(change(json.loads(text)))


def _set(path: str, value):
    def change(rec):
        node = rec
        *parents, last = path.split(".")
        for key in parents:
            node = node[key]
        node[last] = value
        return rec
    return _edit(change)


VALID_JSON_CORRUPTIONS = {
    "method.params is a string": _set("method.params", "degree=3"),
    "seed is a dict": _set("seed", {"a": 1}),
    "method.name is an int": _set("method.name", 7),
    "task.id is a list": _set("task.id", ["lasa", "Angle"]),
    "a metric is a dict": _set("metrics.FinalDistance", {"v": 1}),
    "a metric is 10**400": lambda text: text.replace('"FinalDistance": ', '"FinalDistance": 1'
                                                     + "0" * 400 + ", \"x\": ", 1),
    "a metric is NaN (not JSON)": lambda text: text.replace('"FinalDistance": ',
                                                            '"FinalDistance": NaN, "x": ', 1),
    "task.params is a list": _set("task.params", [1, 2]),
    "status is an int": _set("status", 1),
    "job_id has a slash": _set("job_id", "../x"),
    "timings is a string": _set("timings", "fast"),
    "figures holds a number": _set("figures", [3]),
    "exit_code is a string": _set("exit_code", "0"),
    "certificate values are strings": _set("certificate", {"main": "yes"}),
    "artefacts entry without sha256": _set("artefacts", {"model.pkl": {"size": 1}}),
    "artefacts list dropped from a new record": _edit(
        lambda r: {k: v for k, v in r.items() if k != "artefacts"}),
    "100k-deep nesting": lambda text: text.replace('"details": ', '"details": ' + "[" * 100_000
                                                   + "]" * 100_000 + ', "x": ', 1),
}


@pytest.mark.parametrize("kind", list(VALID_JSON_CORRUPTIONS))
def test_malformed_record_is_corrupt_listed_by_the_report_and_redone(tiny, tmp_path, kind):
    sweep = tmp_path / "sweep"
    good = runner.run_job(tiny(), sweep / "good")
    bad = runner.run_job(tiny(seed=1), sweep / "bad")
    path = sweep / "bad" / "run.json"
    with census.fault(f"run.json: {kind}"):
        path.write_text(VALID_JSON_CORRUPTIONS[kind](path.read_text()))
        with pytest.raises(CorruptRecordError):
            read_run_record(path)
        recs, problems = collect_records(sweep)
        assert [r["job_id"] for r in recs] == [good["job_id"]] and len(problems) == 1
        write_report(sweep)  # never a traceback: the corrupt record is listed
        page = next(sweep.glob("table1_*.md")).read_text()
        assert "Corrupt records skipped" in page and str(path) in page
        redone = runner.run_job(tiny(seed=1), sweep / "bad")
        assert redone["status"] == "ok" and not redone.get("_reused")
        assert redone["metrics"]["FinalDistance"] == bad["metrics"]["FinalDistance"]


@pytest.mark.parametrize("damage", ["truncated", "deleted", "replaced"])
def test_a_damaged_artefact_makes_the_job_unfinished(tiny, tmp_path, damage):
    sweep = tmp_path / "sweep"
    rec = runner.run_job(tiny(), sweep / "job")
    target = sweep / "job" / "rollouts.npz"
    with census.fault(f"rollouts.npz {damage} beside a good run.json"):
        if damage == "truncated":
            target.write_bytes(target.read_bytes()[:20])
        elif damage == "deleted":
            target.unlink()
        else:
            target.write_bytes(b"x" * rec["artefacts"]["rollouts.npz"]["size"])
        assert runner.finished_record(sweep / "job") is None
        recs, problems = collect_records(sweep)
        if damage == "deleted":  # the report's view: not published, the record still holds
            assert [r["job_id"] for r in recs] == [rec["job_id"]] and not problems
        else:
            assert not recs and "rollouts.npz" in problems[0]
        redone = runner.run_job(tiny(), sweep / "job")
        assert not redone.get("_reused") and redone["status"] == "ok"
        assert records.check_artefacts(sweep / "job", redone) is None


def test_committed_records_match_their_artefacts_and_old_records_stay_complete(tmp_path):
    """The committed records that list their artefacts match them, and a record from before
    artefact lists (as every record was until 2026-12-16) is read as complete."""
    paths = sorted((REPO / "results").glob("*/*/run.json"))
    if not paths:
        pytest.skip("no committed results")
    for path in paths:  # models and rollouts are not committed (.gitignore): absent is fine
        rec = read_run_record(path)
        assert records.check_artefacts(path.parent, rec, missing_ok=True) is None, path
    rec = json.loads(paths[0].read_text())
    # an old record: no record_format, no artefact list, so nothing to check against
    assert rec.pop("record_format") >= 2 and rec.pop("artefacts")
    job = tmp_path / "old_job"
    job.mkdir()
    (job / "run.json").write_text(json.dumps(rec))
    assert runner.finished_record(job)["job_id"] == rec["job_id"]
    rec.update(record_format=2, artefacts={"rollouts.npz": {"size": 1, "sha256": "0" * 64}})
    (job / "run.json").write_text(json.dumps(rec))
    assert runner.finished_record(job) is None


def test_a_metric_no_table_can_show_is_recorded_as_a_contract_failure(tiny, tmp_path):
    with census.fault("task returns a dict as a metric"):
        rec = runner.run_job(tiny(task={"name": "dictmetric"}), tmp_path / "job")
        assert rec["status"] == "failed" and rec["failure_kind"] == "ContractError"
        assert "metrics.FinalDistance" in rec["error"] and rec["exit_code"] == 4
        assert read_run_record(tmp_path / "job" / "run.json")["metrics"] == {}


def test_a_failing_end_of_sweep_report_fails_the_sweep_in_one_line(toy_plugin, tmp_path):
    args = ["-m", "method=toy_linear", f"output_root={tmp_path}", "name=rep", *FAST]
    assert run_cli(args, cwd=tmp_path).returncode == 0
    sweep = tmp_path / "rep"
    (src,) = sweep.glob("*/run.json")
    rec = json.loads(src.read_text())
    rec["task"]["protocol"]["protocol"] = "lasa-protocol v0"  # mixed protocols: report refuses
    rec["job_id"] = rec["job_id"][:-10] + "0000000000"
    rec.pop("artefacts"), rec.pop("record_format")
    (sweep / "other").mkdir()
    (sweep / "other" / "run.json").write_text(json.dumps(rec))
    with census.fault("end-of-sweep report raises"):
        out = run_cli(args, cwd=tmp_path)
        assert out.returncode == 1, out.stderr[-2000:]
        assert "UserWarning" not in out.stderr and "Traceback" not in out.stderr
        errors = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert len(errors) == 1 and "the end-of-sweep report failed" in errors[0]
        assert "different protocol versions" in errors[0]


# -- 4. job isolation --------------------------------------------------------------------------
def test_timeout_kills_what_the_job_started(toy_plugin, tmp_path):
    pidfile = tmp_path / "spawned.pid"
    args = ["method=toy_faulty", "method.mode=spawn", "method.hang_s=120", "timeout_s=5",
            f"output_root={tmp_path}", "name=spawn", *FAST]
    with census.fault("job starts a subprocess, then times out"):
        out = run_cli(args, cwd=tmp_path, env={"TOY_SPAWN_PIDFILE": str(pidfile)})
        assert out.returncode == 1 and "time limit of 5 s" in out.stdout
        pid = int(pidfile.read_text())
        deadline = time.time() + 10
        while Path(f"/proc/{pid}").exists() and time.time() < deadline:
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            if stat[0] == "Z":
                break
            time.sleep(0.1)
        alive = Path(f"/proc/{pid}").exists() and \
            Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        assert not alive, "the job's subprocess outlived its timeout"


@pytest.mark.parametrize("how", ["exit", "interrupt"])
def test_plugin_exit_in_process_is_a_recorded_failure(tiny, tmp_path, how):
    with census.fault(f"plugin raises {'SystemExit(0)' if how == 'exit' else 'KeyboardInterrupt'}"
                      " in fit, in-process (timeout_s=0)"):
        rec = runner.run_job(tiny(method={"name": "exiting", "how": how}), tmp_path / "job")
        assert rec["status"] == "failed" and rec["failure_kind"] == "exit"
        assert ("sys.exit(0)" if how == "exit" else "KeyboardInterrupt") in rec["error"]
        assert read_run_record(tmp_path / "job" / "run.json")["failure_kind"] == "exit"


def test_a_sweep_goes_on_after_a_plugin_calls_sys_exit(toy_plugin, tmp_path):
    args = ["-m", "method=toy_faulty", "method.mode=exit,ok", "timeout_s=0",
            f"output_root={tmp_path}", "name=exit", *FAST]
    with census.fault("plugin calls sys.exit(0) in a sweep with timeout_s=0"):
        out = run_cli(args, cwd=tmp_path)
        assert out.returncode == 0, out.stderr[-2000:]
        recs = {r["method"]["params"]["mode"]: r for r in
                (read_run_record(p) for p in (tmp_path / "exit").glob("*/run.json"))}
        assert recs["exit"]["failure_kind"] == "exit" and recs["ok"]["status"] == "ok"
        assert "failed (exit)" in out.stdout


# -- 5. bad input --------------------------------------------------------------------------------
def test_bad_output_names_roots_and_timeouts_exit_with_one_line(toy_plugin, tmp_path):
    root = tmp_path / "out"
    escape = tmp_path / "escape"
    cases = [
        (["name=../escape"], 2, "name must stay inside output_root"),
        (["name=a/../../escape"], 2, "name must stay inside output_root"),
        (["name=/tmp/abs"], 2, "relative to output_root"),
        (["name=a\tb"], 2, "control characters"),
        (["timeout_s=1e300"], 2, "timeout_s must be a number of seconds from 0"),
        (["timeout_s=-1"], 2, "timeout_s must be a number of seconds from 0"),
        (["timeout_s=nan"], 2, "timeout_s must be a number of seconds from 0"),
        (["output_root=/proc/x"], 6, "cannot write /proc/x"),
        (["output_root=/proc"], 6, "cannot write /proc/"),
    ]
    commands = []
    for extra, _, _ in cases:
        base = ["method=toy_linear", f"output_root={root}", *FAST]
        commands += [base + extra, ["-m"] + base + extra]
    results = run_cli_many(commands, cwd=tmp_path)
    for i, (extra, code, text) in enumerate(cases):
        for out in results[2 * i: 2 * i + 2]:
            census.bad_input(f"output setting: {extra[0].split('=')[0]}")
            assert out.returncode == code, (out.args, out.stdout[-1500:], out.stderr[-1500:])
            lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
            assert len(lines) == 1 and lines[0].startswith("lfdbench: error:") and \
                text in lines[0], (out.args, out.stderr)
            assert "Traceback" not in out.stdout + out.stderr
    assert not escape.exists() and not (tmp_path / "out").exists()  # nothing written at all


@pytest.mark.parametrize("kind", ["complex", "string", "shape"])
def test_predict_must_return_real_floats_of_the_right_shape(tiny, tmp_path, kind):
    census.bad_input(f"predict returns {kind} velocities")
    rec = runner.run_job(tiny(method={"name": "oddpredict", "kind": kind}), tmp_path / "job")
    assert rec["status"] == "failed" and rec["failure_kind"] == "ContractError"
    assert "predict must return real floating-point velocities" in rec["error"]
    assert rec["metrics"] == {}
    # the contract checker says the same (check-method, exit code 4)
    ctx = SimpleNamespace(cls=OddPredict, demos=synthetic_demos(),
                          fitted=lambda: OddPredict(kind).fit(None))
    with pytest.raises(AssertionError, match="shape|floating-point"):
        _check_predict(ctx)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_output_files_honour_the_umask(tiny, tmp_path, umask):
    census.bad_input("umask")
    old = os.umask(umask)
    try:
        runner.run_job(tiny(), tmp_path / "job")
    finally:
        os.umask(old)
    for name in ("run.json", "model.pkl", "rollouts.npz"):
        mode = (tmp_path / "job" / name).stat().st_mode & 0o777
        assert mode == 0o666 & ~umask, (name, oct(mode))


# -- 6. solver versions ------------------------------------------------------------------------
def test_solver_pins_match_the_versions_the_committed_records_name():
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = dict(re.match(r"^([A-Za-z0-9_.-]+)==(\S+)$", d).groups() for d in deps if "==" in d)
    paths = sorted((REPO / "results").glob("*/*/run.json"))
    if not paths:
        pytest.skip("no committed results")
    recs = [json.loads(p.read_text()) for p in paths]
    for solver in ("scs", "clarabel"):
        assert solver in pins, f"{solver} is not pinned in pyproject.toml"
        # the runs whose numbers the solver made (a record also names solvers it never called)
        used = [r for r in recs if str((r["method"].get("params") or {}).get("solver", "")).lower()
                == solver]
        assert used, f"no committed run used {solver}"
        named = {r["environment"]["packages"].get(solver) for r in used}
        assert named == {pins[solver]}, (solver, named, pins[solver])
    # and every new record names the versions it ran with
    env = records.environment_info()["packages"]
    assert "scs" in env and "clarabel" in env
