"""The job path of lfdbench/runner.py, unit by unit (issue #20's mutation check).

What a run record holds (README "Reading the outputs", ``lfdbench/records.py``), how each
kind of failure is recorded (the module docstring of ``lfdbench/runner.py``,
``lfdbench/errors.py``'s exit codes, README "Exit codes"), the checks of a fitted model,
``run.json`` written last with its artefacts, and the forked job process (time limit, crash,
its own process group). Fast: in-file fake plugins (registered for the test only), no real
fit; ~20 s in all, most of it forked jobs waiting on their time limits.

Every fixture the tests use is defined here (``scripts/mutation_triage.py`` runs this file
in-process and knows only a file's own fixtures and ``monkeypatch``).
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import io
import json
import os
import random
import signal
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lfdbench import Demonstration, EvalResult, FitFailed, Method, MetricSpec, Options, Task
from lfdbench import registry, runner
from lfdbench.errors import ConfigError, ContractError, LfdBenchError, OutputError
from lfdbench.integrate import ENGINE_COUNTS, IntegratorSettings
from lfdbench.records import (RECORD_FORMAT, RUN_SCHEMA, blas_info, environment_info,
                              read_run_record)

BIB_METHOD = "@article{fake2020method, title={A fake method}, author={Doe, J.}, year={2020}}"
BIB_TASK = "@misc{fake2021task, title={A fake task}, author={Roe, R.}, year={2021}}"
#: what the fake plugins saw, for the tests to read (same process; a forked job's fit
#: reports through fit_info instead)
SEEN: dict = {}


class FakeMethod(Method):
    """x' = -rate x, misbehaving in the way ``mode`` says."""

    name = "fake_decay"
    display_name = "Fake decay"
    order = 7
    version = "2.5"
    reference = "Doe 2020"
    citations = (BIB_METHOD,)
    param_constraints = {"mode": Options([
        "ok", "raise", "fitfailed", "nanfield", "complex", "int", "shape", "exit", "exit3",
        "interrupt", "oserror", "enospc", "outputerror", "memory", "configerror", "contract",
        "hang", "crash", "os_exit", "os_exit6", "os_exit0", "spawn", "mp_child", "late_write",
        "badinfo", "badfigure",
        "figure_enospc", "figure_enospc_nofile"])}

    def __init__(self, mode="ok", rate=1.0, seed=None):
        self.mode, self.rate, self.seed = mode, rate, seed

    def fit(self, demos):
        SEEN.setdefault("fit", []).append(len(demos))
        SEEN["random"] = (random.random(), float(np.random.random()))
        mode = self.mode
        self.fit_info_ = {"pid": os.getpid(), "pgid": os.getpgid(0),
                          "sigint_default": signal.getsignal(signal.SIGINT) is signal.SIG_DFL,
                          "pdeathsig": _pdeathsig(), "n_demos": len(demos)}
        if mode == "raise":
            raise RuntimeError("deliberate failure in fit")
        if mode == "fitfailed":
            raise FitFailed("infeasible", "deliberately infeasible", {"solver": "none", "n": 3})
        if mode == "exit":
            sys.exit(0)
        if mode == "exit3":
            sys.exit(3)
        if mode == "interrupt":
            raise KeyboardInterrupt
        if mode == "oserror":
            raise PermissionError(errno.EACCES, "no entry", "/nowhere/file")
        if mode == "enospc":
            raise OSError(errno.ENOSPC, "No space left on device", "/full/disk/file")
        if mode == "outputerror":
            raise OutputError("cannot write /somewhere: deliberately")
        if mode == "memory":
            raise MemoryError
        if mode == "configerror":
            raise ConfigError("a deliberately bad setting")
        if mode == "contract":
            raise ContractError("a deliberately broken contract")
        if mode == "hang":
            time.sleep(8)
        if mode == "crash":
            os.kill(os.getpid(), signal.SIGKILL)
        if mode == "os_exit":
            os._exit(3)
        if mode == "os_exit0":
            os._exit(0)
        if mode == "late_write":  # past the time limit, then a file no stopped job could write
            time.sleep(2.5)
            Path(os.environ["FAKE_LATE_FILE"]).write_text("still running")
            time.sleep(8)
        if mode == "os_exit6":
            os._exit(OutputError.exit_code)
        if mode == "spawn":
            import subprocess

            child = subprocess.Popen(["sleep", "300"])
            Path(os.environ["FAKE_SPAWN_PIDFILE"]).write_text(str(child.pid))
            if self.rate == 2.0:
                time.sleep(8)  # past the time limit
        if mode == "mp_child":  # a plugin may use multiprocessing itself
            import multiprocessing

            p = multiprocessing.get_context("fork").Process(target=os._exit, args=(0,))
            p.start()
            p.join(10)
            self.fit_info_["mp_child_exit"] = p.exitcode
        self.rate_ = float(self.rate)
        if mode == "badinfo":
            self.fit_info_["certificate"] = {"verified": True}
        return self

    def predict(self, X):
        self._check_fitted()
        X = np.asarray(X, float)
        SEEN.setdefault("predict", []).append(X.copy())
        if self.mode == "nanfield":
            out = -self.rate_ * X
            out[-1, 0] = np.nan
            return out
        if self.mode == "complex":
            return (-self.rate_ * X).astype(complex)
        if self.mode == "int":
            return np.zeros(X.shape, dtype=int)
        if self.mode == "shape":
            return -self.rate_ * X[:, :1]
        return -self.rate_ * X

    def choices(self):
        return {"fitted": self.is_fitted()}

    def write_figures(self, demos, folder):
        if self.mode == "badfigure":
            raise ValueError("no field plot today")
        if self.mode == "figure_enospc":
            raise OSError(errno.ENOSPC, "No space left on device", str(Path(folder) / "f.txt"))
        if self.mode == "figure_enospc_nofile":
            raise OSError(errno.ENOSPC, "No space left on device")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "field.txt"
        path.write_text(f"field of {len(demos)} demos\n")
        return [path]


class FakeTimeIndexed(FakeMethod):
    """A time-indexed method (a DMP-like rollout), its rollout steered by ``mode``."""

    name = "fake_timed"
    time_indexed = True
    param_constraints = {"mode": Options(["ok", "nan_x", "nan_xdot"])}

    def rollout(self, x0, t, **kw):
        SEEN["rollout"] = (np.array(x0), np.array(t))
        x = np.repeat(np.asarray(x0, float), len(t), axis=0)
        xdot = np.zeros_like(x)
        if self.mode == "nan_x":
            x[-1, -1] = np.inf
        if self.mode == "nan_xdot":
            xdot[0, 0] = np.nan
        return [SimpleNamespace(x=x, xdot=xdot)]


class FakeUnloadable(FakeMethod):
    """A registered method whose class cannot be described (label() raises)."""

    name = "fake_unlabelled"

    @classmethod
    def label(cls):
        raise RuntimeError("no label")


def _demo(n, angle, name):
    t = np.linspace(0.5, 3.5, n)  # a clock that does not start at 0
    x0 = np.array([np.cos(angle), np.sin(angle)])
    x = np.exp(-(t - 0.5))[:, None] * x0
    return Demonstration(t=t, x=x, xdot=-x, name=name)


class _BadArray:
    def __array__(self, *args, **kwargs):
        raise RuntimeError("this array cannot be written")


class FakeTask(Task):
    """Two 2-D decaying demonstrations (300 and 50 samples); variants steer the outcome."""

    name = "fake_task"
    display_name = "Fake task"
    version = 3
    metrics = (MetricSpec("Second", unit="m"), MetricSpec("First", unit="m"),
               MetricSpec("TrainingTime", unit="s"), MetricSpec("Absent"))
    table_note = "A note for the table."
    citations = (BIB_TASK,)
    data_licence = "CC0 (made up)"
    param_constraints = {"sets": Options([1, 2, 0]),
                         "outcome": Options(["ok", "skip", "skip_silent", "badarrays",
                                             "nomodelsave", "figure_raises",
                                             "figure_outputerror", "figure_enospc",
                                             "wrongmetric", "noarrays", "ghostfigure",
                                             "engines", "load_fitfailed", "tuplefigure"])}

    def __init__(self, sets=1, outcome="ok"):
        self.sets, self.outcome = sets, outcome

    @property
    def variant(self):
        return f"s{self.sets}"

    @property
    def n_dims(self):
        return 2

    def load(self):
        SEEN["loaded"] = True
        if self.outcome == "load_fitfailed":
            raise FitFailed("no_data", "the data would not load", {"tried": 2})
        self.demos_ = [_demo(300, 0.3, "d1"), _demo(50, 2.0, "d2")]
        return self

    def fingerprint(self):
        return {"sha256": "ab" * 32}

    def protocol(self):
        return {"horizon": 3.0}

    def fit_sets(self):
        if self.sets == 1:
            return {"main": self.demos_}
        return {f"set{k}": self.demos_[k - 1:k] for k in range(1, self.sets + 1)}

    def evaluate(self, models, *, integrator=None, seed=0):
        SEEN["evaluate"] = {"models": sorted(models), "integrator": integrator, "seed": seed}
        arrays = {} if self.outcome == "noarrays" else {"x": np.arange(6.0).reshape(3, 2)}
        if self.outcome == "badarrays":
            arrays = {"x": _BadArray()}
        metrics = {"First": 1.5, "Second": 2.5, "Extra": 7}
        if self.outcome == "wrongmetric":
            metrics["First"] = {"not": "a number"}
        if self.outcome == "engines":  # as the integrator counts the engines of its rollouts
            ENGINE_COUNTS["fake_engine"] += 3
            ENGINE_COUNTS["other_engine"] += 1
        result = EvalResult(metrics=metrics, arrays=arrays, details={"per_demo": [1, 2]},
                            notes={"First": "a note"})
        SEEN["result"] = result
        return result

    def write_figures(self, models, result, folder):
        SEEN["figure_args"] = (models, result, folder)
        if self.outcome == "figure_raises":
            raise RuntimeError("task figure failed")
        if self.outcome == "figure_outputerror":
            raise OutputError("cannot write the task figure")
        if self.outcome == "figure_enospc":
            raise OSError(errno.ENOSPC, "No space left on device")
        path = Path(folder) / "task.txt"
        path.write_text("task figure\n")
        paths = [path]
        if self.outcome == "ghostfigure":
            paths.append(Path(folder) / "never_written.png")
        if self.outcome == "tuplefigure":
            return tuple(paths)
        return paths


class FakePlainTask(FakeTask):
    """A task whose describe() of its own leaves out citations and data_licence."""

    name = "fake_plain"

    def describe(self):
        return {"display_name": "Plain", "metrics": [], "table_note": "", "reference": None}


class FakeUnbuildable(FakeTask):
    """A task whose constructor raises (so the job fails before its task exists)."""

    name = "fake_unbuildable"

    def __init__(self, sets=1, outcome="ok"):
        raise RuntimeError("this task cannot be built")


def _pdeathsig():
    """The parent-death signal of this process (PR_GET_PDEATHSIG), or None off Linux."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        value = ctypes.c_int(0)
        libc.prctl(2, ctypes.byref(value))
        return value.value
    except (OSError, AttributeError):
        return None


FAKES = {"method": (FakeMethod, FakeTimeIndexed, FakeUnloadable),
         "task": (FakeTask, FakePlainTask, FakeUnbuildable)}


@pytest.fixture
def fakes(monkeypatch):
    """The fake plugins as the only registered ones (source ``test plugin (kind)``)."""
    def plugins(kind):
        return {cls.name: registry.PluginInfo(kind, cls.name, f"{__name__}:{cls.__name__}",
                                              f"test plugin ({kind})", cls=cls)
                for cls in FAKES[kind]}

    monkeypatch.setattr(registry, "_plugins", plugins)
    SEEN.clear()
    yield SEEN
    SEEN.clear()


@pytest.fixture
def python_sigint():
    """SIGINT handled by Python's own handler, as in a process started from a terminal (a
    background process of a shell may have it ignored)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


@pytest.fixture
def job_dir():
    with tempfile.TemporaryDirectory() as d:
        yield Path(d) / "job"


def cfg(mode="ok", sets=1, outcome="ok", method="fake_decay", task="fake_task", **extra):
    out = {"method": {"name": method, "mode": mode}, "task": {"name": task, "sets": sets,
                                                              "outcome": outcome},
           "seed": 11, "integrator": {}, "timeout_s": 0, "figures": True,
           "save_rollouts": True, "force": False, "retry_failed": False}
    out.update(extra)
    return out


def run(c, job_dir, **kw):
    rec = runner.run_job(c, job_dir, **kw)
    assert rec == read_run_record(Path(job_dir) / "run.json")  # what it returns is what it wrote
    return rec


def _iso_between(text, t0, t1):
    t = datetime.fromisoformat(text).timestamp()
    assert t0 - 1 <= t <= t1 + 1, (text, t0, t1)


# -- a job that works: what its record holds ---------------------------------------------------
def test_an_ok_record_holds_what_the_readme_lists(fakes, job_dir):
    c = cfg()
    t0 = time.time()
    stages = []
    rec = run(c, job_dir, on_stage=stages.append)
    t1 = time.time()
    assert rec["status"] == "ok" and rec["failure_kind"] is None and rec["error"] is None
    assert rec["exit_code"] == 0 and rec["complete"] is True
    assert stages == ["loading task", "fitting main", "evaluating", "figures"]
    assert rec["schema"] == RUN_SCHEMA == "lfdbench-run-1"
    assert rec["record_format"] == RECORD_FORMAT == 2
    spec = runner.JobSpec.from_config(c)
    assert rec["job_id"] == spec.id == runner.job_id(c) and rec["job_hash"] == runner.job_hash(c)
    # the config as resolved, each plugin node filled with its defaults
    full = {**c, "method": {"name": "fake_decay", "mode": "ok", "rate": 1.0, "seed": None}}
    assert rec["config"] == spec.cfg == full and rec["seed"] == 11
    _iso_between(rec["started"], t0, t1)
    _iso_between(rec["finished"], t0, t1)
    assert rec["started"] <= rec["finished"]
    # the environment gathered once per process, with the BLAS libraries as the job left them
    assert rec["environment"] == json.loads(json.dumps({**environment_info(),
                                                        "blas": blas_info()}))
    assert rec["execution"]["launcher"] == "api" and rec["execution"]["host"]
    # the method: its parameters as fitted (the seed parameter given the job's seed), version,
    # reference, source, labels
    m = rec["method"]
    assert m["name"] == "fake_decay"
    assert m["params"] == {"mode": "ok", "rate": 1.0, "seed": 11}
    assert m["version"] == "2.5" and m["reference"] == "Doe 2020"
    assert m["source"] == "test plugin (method)" and m["time_indexed"] is False
    assert m["display_name"] == "Fake decay" and m["order"] == 7
    assert [x["key"] for x in m["citations"]] == ["fake2020method"]
    assert m["choices"] == {"fitted": True}  # the fitted model's own choices
    info = m["fit_info"]["main"]
    assert info["n_demos"] == 2 and info["pid"] == os.getpid()  # timeout_s 0: in this process
    # the task: its id, parameters, data and protocol, and its description for the report
    t = rec["task"]
    assert t["name"] == "fake_task" and t["id"] == "fake_task/s1-v3" == spec.task_id
    assert t["params"] == {"sets": 1, "outcome": "ok"}
    assert t["version"] == 3 and t["n_dims"] == 2 and t["fingerprint"] == {"sha256": "ab" * 32}
    assert t["protocol"] == {"horizon": 3.0} and t["source"] == "test plugin (task)"
    assert t["display_name"] == "Fake task" and t["table_note"] == "A note for the table."
    assert [x["name"] for x in t["metrics"]] == ["Second", "First", "TrainingTime", "Absent"]
    assert t["reference"] is None and t["data_licence"] == "CC0 (made up)"
    assert [x["key"] for x in t["citations"]] == ["fake2021task"]
    # the metrics in the task's order, a missing one None, extras after them;
    # TrainingTime is the fit's time
    assert list(rec["metrics"]) == ["Second", "First", "TrainingTime", "Absent", "Extra"]
    assert rec["metrics"]["Second"] == 2.5 and rec["metrics"]["First"] == 1.5
    assert rec["metrics"]["Absent"] is None and rec["metrics"]["Extra"] == 7
    fit_s = rec["timings"]["fit_s"]
    assert list(fit_s) == ["main"] and 0 <= fit_s["main"] < 3600  # a duration, not a clock reading
    assert rec["metrics"]["TrainingTime"] == pytest.approx(fit_s["main"], abs=0, rel=1e-12)
    assert rec["metric_notes"] == {"First": "a note"} and rec["details"] == {"per_demo": [1, 2]}
    assert 0 <= rec["timings"]["evaluate_s"] <= rec["timings"]["total_s"] <= t1 - t0 + 1e-3
    assert rec["certificate"] is None
    # the integrator as set, plus which engines ran (no rollout here: none)
    assert {k: v for k, v in rec["integrator"].items() if k != "engines"} == \
        IntegratorSettings().as_dict()
    assert rec["integrator"]["engines"] == {}
    # the evaluation got the job's integrator settings and seed
    assert fakes["evaluate"] == {"models": ["main"], "integrator": IntegratorSettings(),
                                 "seed": 11}
    assert fakes["fit"] == [2]
    # files: model.pkl (one fit set), rollouts.npz, the task's and the model's figures
    assert rec["figures"] == ["task.txt", "field.txt"]
    assert sorted(rec["artefacts"]) == ["field.txt", "model.pkl", "rollouts.npz", "task.txt"]
    for name, entry in rec["artefacts"].items():
        data = (job_dir / name).read_bytes()
        assert entry == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    assert sorted(p.name for p in job_dir.iterdir() if not p.name.startswith(".")) == \
        ["field.txt", "model.pkl", "rollouts.npz", "run.json", "task.txt"]
    assert np.load(job_dir / "rollouts.npz")["x"].tolist() == np.arange(6.0).reshape(3, 2).tolist()


def test_the_integrator_settings_of_the_job_are_recorded_and_used(fakes, job_dir):
    c = cfg(integrator={"rtol": 1e-4, "method": "DOP853"})
    rec = run(c, job_dir)
    settings = IntegratorSettings(rtol=1e-4, method="DOP853")
    assert {k: v for k, v in rec["integrator"].items() if k != "engines"} == settings.as_dict()
    assert fakes["evaluate"]["integrator"] == settings


def test_several_fit_sets_get_a_model_file_and_a_figure_folder_each(fakes, job_dir):
    rec = run(cfg(sets=2, figures=True), job_dir)
    assert rec["status"] == "ok"
    assert sorted(rec["timings"]["fit_s"]) == ["set1", "set2"]
    assert sorted(rec["method"]["fit_info"]) == ["set1", "set2"]
    assert rec["metrics"]["TrainingTime"] == pytest.approx(sum(rec["timings"]["fit_s"].values()))
    assert sorted(rec["artefacts"]) == ["figures-set1/field.txt", "figures-set2/field.txt",
                                        "model-set1.pkl", "model-set2.pkl", "rollouts.npz",
                                        "task.txt"]
    assert rec["figures"] == ["task.txt", "figures-set1/field.txt", "figures-set2/field.txt"]
    assert fakes["fit"] == [1, 1] and fakes["evaluate"]["models"] == ["set1", "set2"]


def test_model_file_names():
    assert runner._model_file("main", 1) == "model.pkl"
    assert runner._model_file("a", 2) == "model-a.pkl"
    assert runner._model_file("b", 3) == "model-b.pkl"


def test_no_fit_set_records_the_unfitted_methods_choices(fakes, job_dir):
    rec = run(cfg(sets=0, figures=False, save_rollouts=False), job_dir)
    assert rec["status"] == "ok" and rec["method"]["choices"] == {"fitted": False}
    assert rec["artefacts"] == {} and rec["timings"].get("fit_s") is None


def test_figures_and_rollouts_can_be_switched_off(fakes, job_dir):
    stages = []
    rec = run(cfg(figures=False, save_rollouts=False), job_dir, on_stage=stages.append)
    assert "figures" not in rec and stages[-1] == "evaluating"
    assert sorted(rec["artefacts"]) == ["model.pkl"]
    assert not (job_dir / "rollouts.npz").exists() and not (job_dir / "task.txt").exists()


def test_a_result_without_arrays_writes_no_rollouts_file(fakes, job_dir):
    rec = run(cfg(outcome="noarrays", figures=False), job_dir)
    assert rec["status"] == "ok" and sorted(rec["artefacts"]) == ["model.pkl"]
    assert not (job_dir / "rollouts.npz").exists()


def test_the_job_seed_seeds_random_and_numpy_and_an_unset_seed_parameter(fakes, job_dir):
    seed = 2**32 + 5  # numpy takes the seed modulo 2**32
    rec = run(cfg(seed=seed, figures=False), job_dir)
    random.seed(seed)
    np.random.seed(5)
    assert fakes["random"] == (random.random(), float(np.random.random()))
    assert rec["method"]["params"]["seed"] == seed and rec["seed"] == seed
    c = cfg(seed=3, figures=False)
    c["method"]["seed"] = 9  # set: kept
    rec = run(c, Path(str(job_dir) + "2"))
    assert rec["method"]["params"]["seed"] == 9


def test_fill_seed_fills_random_state_and_seed_only_when_unset():
    class WithBoth(FakeMethod):
        def __init__(self, mode="ok", random_state=None, seed=None):
            pass

    assert runner._fill_seed(WithBoth, {}, 4) == {"random_state": 4, "seed": 4}
    assert runner._fill_seed(WithBoth, {"random_state": 0, "seed": None}, 4) == \
        {"random_state": 0, "seed": 4}
    params = {"mode": "ok"}
    assert runner._fill_seed(FakeTimeIndexed, params, 4) == {"mode": "ok", "seed": 4}
    assert params == {"mode": "ok"}  # a copy
    assert runner._fill_seed(FakeTask, {"x": 1}, 4) == {"x": 1}  # no seed parameter


def test_seed_everything():
    runner._seed_everything(2**32 + 7)
    a = (random.random(), np.random.random())
    random.seed(2**32 + 7)
    np.random.seed(7)
    assert a == (random.random(), np.random.random())


@pytest.mark.parametrize("outcome,reason", [("skip", "not for this task"), ("skip_silent", None)])
def test_a_skipped_job_is_recorded_with_its_reason(fakes, job_dir, monkeypatch, outcome, reason):
    monkeypatch.setattr(FakeMethod, "skip",
                        lambda self, task: (task.outcome.startswith("skip"), reason))
    stages = []
    rec = run(cfg(outcome=outcome), job_dir, on_stage=stages.append)
    assert rec["status"] == "skipped" and rec["failure_kind"] == "skipped"
    assert rec["error"] == (reason or "skipped") and rec["exit_code"] == 0
    assert stages == ["loading task"] and "fit" not in fakes
    assert rec["artefacts"] == {} and rec["task"]["version"] == 3
    assert 0 <= rec["timings"]["total_s"] < 3600


# -- failures: kind, message, exit code --------------------------------------------------------
@pytest.mark.parametrize("mode,kind,error,code", [
    ("raise", "exception", "RuntimeError: deliberate failure in fit", 1),
    ("fitfailed", "fit_failed:infeasible", "deliberately infeasible", 5),
    ("nanfield", "fit_failed:nonfinite_model",
     "the fitted model for 'main' gives NaN or inf velocities at the training states; "
     "metrics were not computed", 5),
    ("exit", "exit", "the job's plugin code raised sys.exit(0); the job was stopped and the "
                     "sweep goes on", 1),
    ("exit3", "exit", "the job's plugin code raised sys.exit(3); the job was stopped and the "
                      "sweep goes on", 1),
    ("interrupt", "exit", "the job's plugin code raised KeyboardInterrupt; the job was stopped "
                          "and the sweep goes on", 1),
    ("oserror", "exception", "PermissionError: [Errno 13] no entry: '/nowhere/file'", 1),
    ("memory", "MemoryError", "out of memory", 1),
    ("configerror", "invalid_config", "a deliberately bad setting", 2),
    ("contract", "ContractError", "a deliberately broken contract", 4),
])
def test_each_failure_is_recorded_with_its_kind_message_and_exit_code(fakes, job_dir, mode, kind,
                                                                      error, code):
    rec = run(cfg(mode), job_dir)
    assert (rec["status"], rec["failure_kind"], rec["error"], rec["exit_code"]) == \
        ("failed", kind, error, code)
    assert rec["artefacts"] == {} and rec["complete"] is True
    assert not (job_dir / "model.pkl").exists()
    assert "fit_s" in rec["timings"] and rec["method"]["fit_info"]["main"]["n_demos"] == 2
    assert rec["task"]["display_name"] == "Fake task" and rec["method"]["display_name"] == \
        "Fake decay"
    if kind in ("exception", "exit"):
        assert rec["traceback"].startswith("Traceback") and "fit" in rec["traceback"]
    else:
        assert "traceback" not in rec
    if mode == "fitfailed":
        # the failure's own diagnostics beside the fit set's
        assert rec["method"]["fit_info"]["failure"] == {"solver": "none", "n": 3}


def test_a_fit_failure_without_fit_info_still_records_the_failure_info(fakes, job_dir,
                                                                        monkeypatch):
    def no_info(self):
        raise ValueError("no info")

    monkeypatch.setattr(FakeMethod, "fit_info", no_info)
    rec = run(cfg("fitfailed"), job_dir)
    assert rec["method"]["fit_info"] == {
        "main": {"error": "fit_info() raised ValueError: no info"},
        "failure": {"solver": "none", "n": 3}}


def test_a_real_ctrl_c_stops_the_run(fakes, job_dir, monkeypatch, python_sigint):
    """A KeyboardInterrupt that came from SIGINT is re-raised, not recorded."""
    def fit(self, demos):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)

    monkeypatch.setattr(FakeMethod, "fit", fit)
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        runner.run_job(cfg(), job_dir)
    assert not (job_dir / "run.json").exists()
    assert signal.getsignal(signal.SIGINT) is before  # the job's handler is removed again


def test_the_job_installs_its_sigint_handler_only_over_the_default_one(fakes, job_dir,
                                                                       monkeypatch,
                                                                       python_sigint):
    seen = []

    def fit(self, demos):
        seen.append(signal.getsignal(signal.SIGINT))
        raise KeyboardInterrupt

    monkeypatch.setattr(FakeMethod, "fit", fit)
    rec = run(cfg(), job_dir)
    assert rec["failure_kind"] == "exit"
    assert callable(seen[0]) and seen[0] is not signal.default_int_handler
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    custom = lambda signum, frame: None  # noqa: E731
    old = signal.signal(signal.SIGINT, custom)
    try:
        rec = run(cfg(), Path(str(job_dir) + "2"))
        assert seen[-1] is custom and rec["failure_kind"] == "exit"
        assert signal.getsignal(signal.SIGINT) is custom
    finally:
        signal.signal(signal.SIGINT, old)


@pytest.mark.parametrize("mode", ["outputerror", "enospc"])
def test_an_output_failure_raises_and_writes_no_record(fakes, job_dir, mode):
    with pytest.raises(OutputError) as err:
        runner.run_job(cfg(mode), job_dir)
    if mode == "enospc":
        assert "/full/disk/file" in str(err.value)
    else:
        assert str(err.value) == "cannot write /somewhere: deliberately"
    assert not (job_dir / "run.json").exists()


@pytest.mark.parametrize("seed", ["3", 2.0, True, None])
def test_a_seed_that_is_no_integer_fails_the_job_before_the_task_is_built(fakes, job_dir, seed):
    rec = run(cfg(seed=seed), job_dir)
    assert rec["failure_kind"] == "invalid_config" and rec["exit_code"] == 2
    assert rec["error"] == f"seed must be an integer, got {seed!r}"
    assert rec["seed"] == seed and "loaded" not in fakes
    # labelled for the report all the same
    assert rec["method"]["display_name"] == "Fake decay"
    assert rec["task"]["display_name"] == "Fake task" and rec["task"]["id"] == "fake_task/s1-v3"
    assert "version" not in rec["task"]


def test_a_missing_seed_is_seed_0(fakes, job_dir):
    c = cfg()
    del c["seed"]
    rec = run(c, job_dir)
    assert rec["status"] == "ok" and rec["method"]["params"]["seed"] == 0
    assert fakes["evaluate"]["seed"] == 0 and rec["seed"] is None


def test_an_unbuildable_task_is_an_exception_and_the_method_is_still_labelled(fakes, job_dir):
    rec = run(cfg(task="fake_unbuildable"), job_dir)
    assert rec["failure_kind"] == "exception"
    assert rec["error"] == "RuntimeError: this task cannot be built"
    assert rec["method"]["display_name"] == "Fake decay" and "display_name" not in rec["task"]
    assert rec["task"]["id"] is None


def test_a_bad_integrator_setting_fails_the_job(fakes, job_dir):
    rec = run(cfg(integrator={"rtol": -1.0}), job_dir)
    assert rec["failure_kind"] == "invalid_config" and "rtol" in rec["error"]
    assert rec["exit_code"] == 2 and rec["task"]["display_name"] == "Fake task"


def test_a_failure_after_the_models_were_saved_lists_no_artefacts(fakes, job_dir):
    rec = run(cfg(outcome="badarrays"), job_dir)
    assert rec["status"] == "failed" and rec["failure_kind"] == "exception"
    assert rec["error"] == "RuntimeError: this array cannot be written"
    assert (job_dir / "model.pkl").exists() and rec["artefacts"] == {}


# -- figures -----------------------------------------------------------------------------------
@pytest.mark.parametrize("mode,outcome,error", [
    ("ok", "figure_raises", "RuntimeError: task figure failed"),
    ("badfigure", "ok", "main: ValueError: no field plot today"),
    ("badfigure", "figure_raises", "RuntimeError: task figure failed; "
                                   "main: ValueError: no field plot today"),
])
def test_a_figure_that_fails_is_noted_and_never_fails_the_job(fakes, job_dir, mode, outcome,
                                                              error):
    rec = run(cfg(mode, outcome=outcome), job_dir)
    assert rec["status"] == "ok" and rec["figures_error"] == error
    assert rec["figures"] == [p for p in ("task.txt", "field.txt")
                              if (job_dir / p).exists()]
    assert "model.pkl" in rec["artefacts"]


def test_a_figure_error_of_the_second_fit_set_names_it(fakes, job_dir):
    rec = run(cfg("badfigure", sets=2), job_dir)
    assert rec["figures_error"] == ("set1: ValueError: no field plot today; "
                                    "set2: ValueError: no field plot today")
    assert rec["figures"] == ["task.txt"]


@pytest.mark.parametrize("mode,outcome,where", [
    ("ok", "figure_outputerror", None), ("ok", "figure_enospc", "job"),
    ("figure_enospc", "ok", "f.txt")])
def test_a_full_disk_while_drawing_is_an_output_failure(fakes, job_dir, mode, outcome, where):
    with pytest.raises(OutputError) as err:
        runner.run_job(cfg(mode, outcome=outcome), job_dir)
    if where is None:
        assert str(err.value) == "cannot write the task figure"
    else:
        assert where in str(err.value)
    assert not (job_dir / "run.json").exists()


def test_raise_if_output_error_passes_other_errors():
    runner._raise_if_output_error(ValueError("x"), Path("/tmp"))
    runner._raise_if_output_error(OSError(errno.EACCES, "denied"), Path("/tmp"))
    with pytest.raises(OutputError) as err:
        runner._raise_if_output_error(OSError(errno.EDQUOT, "quota"), Path("/some/folder"))
    assert "/some/folder" in str(err.value)
    with pytest.raises(OutputError) as err:
        runner._raise_if_output_error(OSError(errno.ENOSPC, "full", "/a/file"), Path("/b"))
    assert "/a/file" in str(err.value) and "/b" not in str(err.value)
    exc = OutputError("mine")
    with pytest.raises(OutputError) as err:
        runner._raise_if_output_error(exc, Path("/b"))
    assert err.value is exc


def test_a_figure_reported_but_not_written_is_not_an_artefact(fakes, job_dir):
    rec = run(cfg(outcome="ghostfigure"), job_dir)
    assert rec["status"] == "ok" and "never_written.png" in rec["figures"]
    assert "never_written.png" not in rec["artefacts"] and "task.txt" in rec["artefacts"]


# -- the fitted model's checks -----------------------------------------------------------------
def test_the_finite_check_predicts_at_every_hundredth_training_state(fakes):
    """A 300-sample demonstration gives every third state (100), a 50-sample one every state."""
    task = FakeTask().load()
    model = FakeMethod().fit(task.demos_)
    fakes.pop("predict", None)
    runner._check_finite_model(model, task.demos_, "main")
    (X,) = fakes["predict"]
    assert np.array_equal(X, np.vstack([task.demos_[0].x[::3], task.demos_[1].x]))


@pytest.mark.parametrize("mode,got", [("complex", "complex128 of shape (150, 2)"),
                                      ("int", "int64 of shape (150, 2)"),
                                      ("shape", "float64 of shape (150, 1)")])
def test_a_model_whose_predict_breaks_the_contract_is_a_contract_error(fakes, job_dir, mode, got):
    rec = run(cfg(mode), job_dir)
    assert rec["failure_kind"] == "ContractError" and rec["exit_code"] == 4
    assert rec["error"] == ("the fitted model for 'main': predict must return real "
                            f"floating-point velocities of shape (150, 2), got {got}")


def test_the_finite_check_names_the_fit_set(fakes):
    task = FakeTask().load()
    model = FakeMethod("nanfield").fit(task.demos_)
    with pytest.raises(FitFailed) as err:
        runner._check_finite_model(model, task.demos_, "set2")
    assert err.value.status == "nonfinite_model"
    assert err.value.message == ("the fitted model for 'set2' gives NaN or inf velocities at the "
                                 "training states; metrics were not computed")
    assert err.value.info == {}
    with pytest.raises(ContractError) as err:
        runner._check_finite_model(FakeMethod("complex").fit(task.demos_), task.demos_, "set2")
    assert str(err.value).startswith("the fitted model for 'set2': predict")


def test_an_inf_velocity_is_caught_as_well(fakes, monkeypatch):
    task = FakeTask().load()
    model = FakeMethod().fit(task.demos_)
    monkeypatch.setattr(FakeMethod, "predict", lambda self, X: np.where(X > 0.9, np.inf, -X))
    with pytest.raises(FitFailed):
        runner._check_finite_model(model, task.demos_, "main")


def test_a_warning_of_predict_is_silenced(fakes, monkeypatch):
    import warnings

    task = FakeTask().load()
    model = FakeMethod().fit(task.demos_)
    monkeypatch.setattr(FakeMethod, "predict", lambda self, X: np.zeros_like(X) / np.zeros_like(X))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FitFailed):  # 0/0 is NaN: no RuntimeWarning raised on the way
            runner._check_finite_model(model, task.demos_, "main")


@pytest.mark.parametrize("mode,ok", [("ok", True), ("nan_x", False), ("nan_xdot", False)])
def test_a_time_indexed_model_is_checked_on_its_rollout_of_the_first_demo(fakes, job_dir, mode,
                                                                          ok):
    rec = run(cfg(mode, method="fake_timed", figures=False), job_dir)
    assert rec["method"]["time_indexed"] is True
    x0, t = fakes["rollout"]
    d = FakeTask().load().demos_[0]
    assert np.array_equal(x0, d.x[:1]) and np.array_equal(t, d.t - d.t[0])
    if ok:
        assert rec["status"] == "ok"
    else:
        assert rec["failure_kind"] == "fit_failed:nonfinite_model"
    assert "predict" not in fakes


# -- certificates ------------------------------------------------------------------------------
def test_certificate_summary_per_fit_set():
    assert runner._certificate_summary({}) is None
    assert runner._certificate_summary({"a": {}, "b": {"certificate": None}}) is None
    assert runner._certificate_summary({"a": {"certificate": {"verified": False}}}) == \
        {"a": False}
    assert runner._certificate_summary({"a": {"certificate": {"verified": True}}, "b": "x",
                                        "c": {"certificate": "yes"}}) == \
        {"a": True, "b": None, "c": None}
    assert runner._certificate_summary({"a": {"certificate": {}}}) is None


def test_a_verified_certificate_is_in_the_record(fakes, job_dir):
    rec = run(cfg("badinfo", figures=False), job_dir)
    assert rec["certificate"] == {"main": True}


def test_safe_fit_info():
    class Broken:
        def fit_info(self):
            raise KeyError("k")

    assert runner._safe_fit_info(Broken()) == {"error": "fit_info() raised KeyError: 'k'"}
    ok = SimpleNamespace(fit_info=lambda: {"a": np.float64(1.5), "b": (1, 2)})
    assert runner._safe_fit_info(ok) == {"a": 1.5, "b": [1, 2]}


# -- the record: base fields, labels, run.json -------------------------------------------------
def test_base_record_fields(fakes):
    c = cfg()
    c["method"]["name"] = "fake_decay"
    spec = runner.JobSpec.from_config(c)
    t0 = time.time()
    rec = runner._base_record(spec)
    assert rec["schema"] == "lfdbench-run-1" and rec["record_format"] == 2
    assert rec["job_id"] == spec.id and rec["job_hash"] == spec.hash
    assert [rec[k] for k in ("status", "failure_kind", "error", "exit_code")] == [None] * 4
    assert rec["config"] is spec.cfg and rec["seed"] == 11
    assert rec["method"] == {"name": "fake_decay",
                             "params": {"mode": "ok", "rate": 1.0, "seed": None}}
    assert rec["task"] == {"name": "fake_task", "id": "fake_task/s1-v3",
                           "params": {"sets": 1, "outcome": "ok"}}
    assert rec["metrics"] == {} and rec["metric_notes"] == {} and rec["timings"] == {}
    assert rec["environment"] == environment_info()
    assert set(rec["execution"]) >= {"launcher", "host"}
    _iso_between(rec["started"], t0, time.time())
    assert list(rec)[:9] == ["schema", "record_format", "job_id", "job_hash", "status",
                             "failure_kind", "error", "exit_code", "config"]


@pytest.mark.parametrize("seed,recorded", [(None, None), ("x", "x"), (2.5, 2.5), (True, True),
                                           ([1, 2], "[1, 2]"), ({"a": 1}, "{'a': 1}")])
def test_base_record_keeps_a_seed_as_given_but_always_a_scalar(fakes, seed, recorded):
    spec = runner.JobSpec.from_config(cfg(seed=seed))
    assert runner._base_record(spec)["seed"] == recorded


def test_base_record_of_configs_without_method_or_task(fakes):
    rec = runner._base_record(runner.JobSpec.from_config({"seed": 1}))
    assert rec["method"] == {"name": None, "params": {}}
    assert rec["task"] == {"name": None, "id": None, "params": {}}
    rec = runner._base_record(runner.JobSpec.from_config(
        {"method": {"name": ""}, "task": {"name": 5, "a": 1}}))
    assert rec["method"]["name"] is None and rec["task"]["name"] == "5"
    assert rec["task"]["params"] == {"a": 1}


def test_name_or_none():
    assert runner._name_or_none(None) is None and runner._name_or_none("") is None
    assert runner._name_or_none("vfp") == "vfp" and runner._name_or_none(3) == "3"


def test_describe_plugins_labels_as_far_as_the_plugins_load(fakes):
    spec = runner.JobSpec.from_config(cfg())
    rec = runner._base_record(spec)
    runner._describe_plugins(rec, spec)
    assert rec["method"]["display_name"] == "Fake decay" and rec["method"]["order"] == 7
    assert rec["method"]["citations"][0]["key"] == "fake2020method"
    assert rec["task"]["display_name"] == "Fake task"
    assert rec["task"]["citations"][0]["key"] == "fake2021task"
    assert rec["task"]["data_licence"] == "CC0 (made up)" and rec["task"]["id"] == "fake_task/s1-v3"
    # a method that cannot be described: the task still is
    spec = runner.JobSpec.from_config(cfg(method="fake_unlabelled"))
    rec = runner._base_record(spec)
    runner._describe_plugins(rec, spec)
    assert set(rec["method"]) == {"name", "params"} and rec["task"]["display_name"] == "Fake task"
    # an unknown method and task: nothing added, nothing raised
    spec = runner.JobSpec.from_config(cfg(method="nothing", task="nothing"))
    rec = runner._base_record(spec)
    runner._describe_plugins(rec, spec)
    assert set(rec["method"]) == {"name", "params"} and set(rec["task"]) == {"name", "id", "params"}
    # a task parameter the task does not take: the task is not described
    c = cfg()
    c["task"]["nope"] = 1
    spec = runner.JobSpec.from_config(c)
    rec = runner._base_record(spec)
    runner._describe_plugins(rec, spec)
    assert "display_name" not in rec["task"] and rec["method"]["display_name"] == "Fake decay"


def test_describe_plugins_uses_the_built_task_and_fills_what_its_describe_leaves_out(fakes):
    spec = runner.JobSpec.from_config(cfg(task="fake_plain"))
    rec = runner._base_record(spec)
    runner._describe_plugins(rec, spec, FakePlainTask(sets=2))
    assert rec["task"]["display_name"] == "Plain"
    assert rec["task"]["citations"][0]["key"] == "fake2021task"
    assert rec["task"]["data_licence"] == "CC0 (made up)"
    built = FakeTask(sets=2)
    built.describe = lambda: {"display_name": "built", "citations": [], "data_licence": "x"}
    rec = runner._base_record(spec)
    runner._describe_plugins(rec, spec, built)
    assert rec["task"]["display_name"] == "built"
    assert rec["task"]["citations"] == [] and rec["task"]["data_licence"] == "x"


def test_finish_writes_run_json_last_with_its_artefacts(job_dir):
    job_dir.mkdir(parents=True)
    (job_dir / "a.bin").write_bytes(b"abc")
    (job_dir / "sub").mkdir()
    (job_dir / "sub" / "b.txt").write_text("hello")
    rec = _minimal_record("ok")
    t0 = time.time() - 2.0
    out = runner._finish(rec, str(job_dir), t0,
                         [job_dir / "a.bin", str(job_dir / "sub" / "b.txt"), job_dir / "missing",
                          Path("/etc/hostname")])
    assert out == read_run_record(job_dir / "run.json")
    assert out["artefacts"] == {
        "a.bin": {"size": 3, "sha256": hashlib.sha256(b"abc").hexdigest()},
        "sub/b.txt": {"size": 5, "sha256": hashlib.sha256(b"hello").hexdigest()}}
    assert 2.0 <= out["timings"]["total_s"] < 3600
    assert out["exit_code"] == 0 and out["complete"] is True
    _iso_between(out["finished"], time.time() - 5, time.time())
    assert not [p for p in job_dir.iterdir() if p.name.endswith(".tmp")]


def test_finish_without_a_start_time_keeps_the_total(job_dir):
    job_dir.mkdir(parents=True)
    rec = _minimal_record("failed", failure_kind="timeout")
    rec["timings"]["total_s"] = 12.5
    out = runner._finish(rec, job_dir, None)
    assert out["timings"]["total_s"] == 12.5 and out["exit_code"] == 1 and out["artefacts"] == {}


@pytest.mark.parametrize("status,kind,code", [("ok", None, 0), ("skipped", "skipped", 0),
                                              ("failed", "invalid_config", 2),
                                              ("failed", "fit_failed:x", 5),
                                              ("failed", "exception", 1)])
def test_finish_sets_the_exit_code_of_a_failed_record_only(job_dir, status, kind, code):
    job_dir.mkdir(parents=True)
    out = runner._finish(_minimal_record(status, failure_kind=kind), job_dir, time.time())
    assert out["exit_code"] == code


def test_a_record_that_breaks_the_schema_is_written_as_a_contract_failure(fakes, job_dir):
    rec = run(cfg(outcome="wrongmetric"), job_dir)
    assert rec["status"] == "failed" and rec["failure_kind"] == "ContractError"
    assert rec["exit_code"] == 4
    assert rec["error"].startswith("the job's run record does not fit the record schema (")
    assert rec["error"].endswith("); a plugin returned a value of the wrong kind")
    assert "metrics" in rec["error"]
    assert rec["metrics"] == {} and rec["metric_notes"] == {} and rec["details"] is None
    assert rec["certificate"] is None and rec["figures"] is None
    assert rec["complete"] is True


def test_a_record_that_cannot_be_made_valid_raises(job_dir):
    job_dir.mkdir(parents=True)
    rec = _minimal_record("ok")
    rec["job_hash"] = 5  # outside what a plugin fills in
    with pytest.raises(LfdBenchError) as err:
        runner._finish(rec, job_dir, time.time())
    assert str(err.value).startswith("cannot make a valid run record for fake__job: ")
    assert "job_hash" in str(err.value)
    assert not (job_dir / "run.json").exists()


def _minimal_record(status, failure_kind=None):
    spec = SimpleNamespace(cfg={"seed": 1}, id="fake__job", hash="0" * 16, task_id=None)
    rec = runner._base_record(spec)
    rec.update(status=status, failure_kind=failure_kind,
               error=None if failure_kind is None else "why")
    return rec


def test_write_failure_labels_and_times_the_record(fakes, job_dir):
    job_dir.mkdir(parents=True)
    spec = runner.JobSpec.from_config(cfg())
    started = time.time() - 3.0
    rec = runner._write_failure(spec, job_dir, "timeout", "too slow", started)
    assert rec == read_run_record(job_dir / "run.json")
    assert (rec["status"], rec["failure_kind"], rec["error"], rec["exit_code"]) == \
        ("failed", "timeout", "too slow", 1)
    assert 3.0 <= rec["timings"]["total_s"] < 3600
    assert rec["method"]["display_name"] == "Fake decay" and rec["task"]["display_name"] == \
        "Fake task"
    assert rec["job_id"] == spec.id and rec["artefacts"] == {}


# -- run_job: the folder, the lock, stale files -------------------------------------------------
def test_run_job_makes_the_folder_and_redoes_a_corrupt_record(fakes, job_dir):
    deep = job_dir / "a" / "b"
    rec = run(cfg(figures=False), deep)
    assert rec["status"] == "ok"
    (deep / "run.json").write_text("{ not json")
    (deep / f".model.pkl.{2**22 + 12345}.abc.tmp").write_text("left by a killed writer")
    again = run(cfg(figures=False), deep)
    assert not again.get("_reused") and again["status"] == "ok"
    assert not [p for p in deep.iterdir() if p.name.endswith(".tmp")]


def test_run_job_reports_a_folder_it_cannot_make(fakes, job_dir):
    job_dir.parent.joinpath("file").write_text("x")
    with pytest.raises(OutputError) as err:
        runner.run_job(cfg(), job_dir.parent / "file" / "job")
    assert str(job_dir.parent / "file" / "job") in str(err.value)


def test_run_job_checks_the_execution_keys_first(fakes, job_dir):
    with pytest.raises(ConfigError, match="timeout_s"):
        runner.run_job(cfg(timeout_s=-1), job_dir)
    assert not job_dir.exists()


def test_a_run_that_waited_for_the_lock_reuses_what_the_other_run_wrote(fakes, job_dir,
                                                                        monkeypatch):
    """Even with force: the record the other run just wrote is this job's result."""
    from contextlib import contextmanager

    first = run(cfg(figures=False), job_dir)
    waits = []

    @contextmanager
    def waited_lock(folder, on_wait=None):
        on_wait(4242)
        waits.append(folder)
        yield True

    monkeypatch.setattr(runner, "job_lock", waited_lock)
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    again = runner.run_job(cfg(figures=False, force=True), job_dir)
    assert again["_reused"] is True and again["finished"] == first["finished"]
    assert waits == [job_dir]
    assert sys.stderr.getvalue() == (f"lfdbench: job {first['job_id']} is being run by another "
                                     "lfdbench process (pid 4242); waiting for it to finish\n")
    # retry_failed likewise
    again = runner.run_job(cfg(figures=False, retry_failed=True, force=True), job_dir)
    assert again["_reused"] is True


def test_a_run_that_did_not_wait_applies_force(fakes, job_dir, monkeypatch):
    from contextlib import contextmanager

    first = run(cfg(figures=False), job_dir)

    @contextmanager
    def free_lock(folder, on_wait=None):
        yield False

    calls = []
    real = runner._reusable

    def spy(spec, job_cfg, job_dir):
        calls.append(dict(job_cfg))
        return real(spec, job_cfg, job_dir)

    monkeypatch.setattr(runner, "job_lock", free_lock)
    monkeypatch.setattr(runner, "_reusable", spy)
    again = runner.run_job(cfg(figures=False, force=True), job_dir)
    assert not again.get("_reused") and again["started"] >= first["finished"]
    assert [c["force"] for c in calls] == [True, True]


def test_say_waiting(fakes, monkeypatch):
    spec = runner.JobSpec.from_config(cfg())
    for pid, who in ((77, " (pid 77)"), (None, ""), (0, "")):
        buf = io.StringIO()
        monkeypatch.setattr(sys, "stderr", buf)
        runner._say_waiting(spec, pid)
        assert buf.getvalue() == (f"lfdbench: job {spec.id} is being run by another lfdbench "
                                  f"process{who}; waiting for it to finish\n")


def test_execute_job_takes_a_config_or_a_spec(fakes, job_dir):
    job_dir.mkdir(parents=True)
    rec = runner.execute_job(cfg(figures=False), str(job_dir))
    assert rec["status"] == "ok" and (job_dir / "run.json").exists()
    spec = runner.JobSpec.from_config(cfg(figures=False, seed=4))
    rec = runner.execute_job(spec, job_dir, on_stage=None)
    assert rec["seed"] == 4 and rec["job_id"] == spec.id


# -- the forked job process ---------------------------------------------------------------------
def test_a_job_with_a_time_limit_runs_in_its_own_process_group(fakes, job_dir):
    rec = run(cfg(timeout_s=60, figures=False), job_dir)
    assert rec["status"] == "ok"
    info = rec["method"]["fit_info"]["main"]
    assert info["pid"] != os.getpid() and info["pgid"] == info["pid"]  # leads its group
    assert info["sigint_default"] is True  # Ctrl-C goes to the parent, which stops the job
    if _pdeathsig() is not None:
        assert info["pdeathsig"] == signal.SIGKILL  # it dies with its parent


def test_a_job_past_its_time_limit_is_stopped_and_recorded(fakes, job_dir):
    rec = run(cfg("hang", timeout_s=0.5), job_dir)
    assert (rec["status"], rec["failure_kind"], rec["exit_code"]) == ("failed", "timeout", 1)
    assert rec["error"] == "job exceeded its time limit of 0.5 s and was stopped"
    assert 0.5 <= rec["timings"]["total_s"] < 3600
    assert rec["method"]["display_name"] == "Fake decay" and rec["task"]["id"] == "fake_task/s1-v3"


def _gone(pid, wait=5.0):
    end = time.time() + wait
    while time.time() < end:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("rate,status", [(1.0, "ok"), (2.0, "timeout")])
def test_what_a_job_started_goes_with_it(fakes, job_dir, monkeypatch, rate, status):
    pidfile = Path(tempfile.mkdtemp()) / "pid"
    monkeypatch.setenv("FAKE_SPAWN_PIDFILE", str(pidfile))
    c = cfg("spawn", timeout_s=1.0, figures=False)
    c["method"]["rate"] = rate
    rec = run(c, job_dir)
    assert (rec["failure_kind"] or "ok") == status
    pid = int(pidfile.read_text())
    try:
        assert _gone(pid), "the job's subprocess outlived it"
    finally:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.parametrize("mode,error", [
    ("crash", "worker process died with signal 9"),
    ("os_exit", "worker process exited with code 3 without a record"),
    ("os_exit0", "worker process exited with code 0 without a record"),
    ("os_exit6", "worker process exited with code 6 without a record")])
def test_a_job_process_that_ends_without_a_record_is_recorded_as_crashed(fakes, job_dir, mode,
                                                                         error):
    rec = run(cfg(mode, timeout_s=30), job_dir)
    assert (rec["status"], rec["failure_kind"], rec["error"], rec["exit_code"]) == \
        ("failed", "crashed", error, 1)
    assert rec["task"]["display_name"] == "Fake task" and rec["timings"]["total_s"] < 3600


@pytest.mark.parametrize("mode", ["outputerror", "enospc"])
def test_an_output_failure_in_the_job_process_is_raised_by_the_parent(fakes, job_dir, mode):
    with pytest.raises(OutputError) as err:
        runner.run_job(cfg(mode, timeout_s=30), job_dir)
    if mode == "outputerror":
        assert str(err.value) == "cannot write /somewhere: deliberately"
    else:
        assert "/full/disk/file" in str(err.value)
    assert not (job_dir / "run.json").exists()


def test_kill_group_of_nothing_and_of_a_finished_group():
    runner._kill_group(None)
    import subprocess

    p = subprocess.Popen(["sleep", "30"], start_new_session=True)
    runner._kill_group(p.pid)
    assert p.wait(5) == -signal.SIGKILL
    runner._kill_group(p.pid)  # gone: no error


def test_draw_once_draws_once_per_process(monkeypatch):
    monkeypatch.setattr(runner, "_drawn", [])
    runner._draw_once()
    assert runner._drawn == [True]
    runner._draw_once()
    assert runner._drawn == [True]


def test_import_before_fork_warms_up_the_figures_only_when_drawn(fakes, monkeypatch):
    monkeypatch.setattr(runner, "_drawn", [])
    spec = runner.JobSpec.from_config(cfg())
    runner._import_before_fork(spec, {"figures": False})
    assert runner._drawn == []
    runner._import_before_fork(spec, {})
    assert runner._drawn == [True]
    runner._import_before_fork(runner.JobSpec.from_config(cfg(method="nope", task="nope")), {})


# -- written for the survivors of the triage (tests/MUTATIONS.md) -------------------------------
@pytest.mark.parametrize("kind", ["method", "task"])
def test_a_plugin_node_without_a_name_fails_the_job_with_the_message_naming_it(fakes, job_dir,
                                                                              kind):
    c = cfg()
    del c[kind]["name"]
    rec = run(c, job_dir)
    assert rec["failure_kind"] == "invalid_config" and rec["exit_code"] == 2
    assert rec["error"] == f"{kind} config has no 'name' (choose one with {kind}=NAME)"


def test_the_job_builds_its_task_once(fakes, job_dir, monkeypatch):
    """The description for the report comes from the task the job built (``_describe_plugins``
    takes it), not from a second one built from the config."""
    built = []
    real_init = FakeTask.__init__

    def counting_init(self, sets=1, outcome="ok"):
        built.append(sets)
        real_init(self, sets, outcome)

    monkeypatch.setattr(FakeTask, "__init__", counting_init)
    spec = runner.JobSpec.from_config(cfg(figures=False))
    built.clear()
    job_dir.mkdir(parents=True)
    rec = runner.execute_job(spec, job_dir)
    assert rec["status"] == "ok" and built == [1]


def test_the_record_counts_the_engines_of_the_evaluation_only(fakes, job_dir, monkeypatch):
    monkeypatch.setitem(ENGINE_COUNTS, "fake_engine", 2)  # rollouts before this job
    monkeypatch.setitem(ENGINE_COUNTS, "earlier_engine", 4)
    rec = run(cfg(outcome="engines", figures=False), job_dir)
    assert rec["integrator"]["engines"] == {"fake_engine": 3, "other_engine": 1}
    del ENGINE_COUNTS["other_engine"]


def test_figures_and_rollouts_are_written_where_the_config_leaves_the_keys_out(fakes, job_dir):
    c = cfg()
    del c["figures"], c["save_rollouts"]
    rec = run(c, job_dir)
    assert sorted(rec["artefacts"]) == ["field.txt", "model.pkl", "rollouts.npz", "task.txt"]
    models, result, folder = fakes["figure_args"]
    assert result is fakes["result"] and folder == job_dir and list(models) == ["main"]
    assert isinstance(models["main"], FakeMethod) and models["main"].is_fitted()


class _FakeRK45:
    """Stands in for lfdbench._rk45 or lfdbench._bdf (numba): counts warm-ups."""

    NUMBA_VERSION = "0.0-fake"

    def __init__(self):
        self.warmed = 0

    def warm_up(self):
        self.warmed += 1
        return 0.25

    def warm_up_seconds(self):
        return 0.25

    def cache_folder(self):
        return Path("/fake/numba/cache")


class FakePolynomial(FakeMethod):
    """A method whose fitted field is a polynomial (``Method.polynomial`` callable)."""

    name = "fake_poly"

    def polynomial(self):
        raise AssertionError("the fake evaluation integrates nothing")


@pytest.fixture
def fake_rk45(monkeypatch):
    import lfdbench
    from lfdbench import integrate

    fake = _FakeRK45()
    fake.bdf = _FakeRK45()  # the compiled BDF, loaded with it
    monkeypatch.setitem(sys.modules, "lfdbench._rk45", fake)
    monkeypatch.setattr(lfdbench, "_rk45", fake, raising=False)
    monkeypatch.setitem(sys.modules, "lfdbench._bdf", fake.bdf)
    monkeypatch.setattr(lfdbench, "_bdf", fake.bdf, raising=False)
    monkeypatch.setattr(integrate, "_ENGINE_OVERRIDE", [])
    monkeypatch.setenv("LFDBENCH_COMPILED_RK45", "1")
    monkeypatch.setitem(FAKES, "method", FAKES["method"] + (FakePolynomial,))
    return fake


def test_a_polynomial_model_loads_the_compiled_engine_before_the_evaluation(fakes, fake_rk45,
                                                                          job_dir):
    rec = run(cfg(method="fake_poly", figures=False), job_dir)
    assert rec["status"] == "ok" and fake_rk45.warmed == 1 and fake_rk45.bdf.warmed == 1
    compiled = rec["integrator"]["compiled"]
    assert sorted(compiled) == ["cache", "kernel", "load_s", "numba"]
    assert compiled["kernel"].startswith("lfdbench._rk45 ") and "RK45" in compiled["kernel"]
    assert "lfdbench._bdf" in compiled["kernel"]
    assert compiled["numba"] == "0.0-fake" and compiled["cache"] == "/fake/numba/cache"
    assert compiled["load_s"] == 0.5  # both kernels' first load


def test_prepare_engines_only_for_a_polynomial_field_on_the_compiled_engine(fake_rk45,
                                                                          monkeypatch):
    poly, plain = FakePolynomial(), FakeMethod()
    for models in ({}, {"a": plain}, {"a": plain, "b": SimpleNamespace(polynomial=None)}):
        rec = {"integrator": {}}
        runner._prepare_engines(models, rec)
        assert rec == {"integrator": {}} and fake_rk45.warmed == 0
    rec = {"integrator": {"rtol": 1}}
    runner._prepare_engines({"a": plain, "b": poly}, rec)  # any model that is polynomial
    assert fake_rk45.warmed == 1 and fake_rk45.bdf.warmed == 1 and rec["integrator"]["rtol"] == 1
    assert rec["integrator"]["compiled"]["load_s"] == 0.5
    monkeypatch.setenv("LFDBENCH_COMPILED_RK45", "0")
    rec = {"integrator": {}}
    runner._prepare_engines({"b": poly}, rec)
    assert rec == {"integrator": {}} and fake_rk45.warmed == 1


def test_import_before_fork_loads_the_compiled_engine_for_a_polynomial_method(fakes, fake_rk45,
                                                                            monkeypatch):
    monkeypatch.setattr(runner, "_drawn", [True])
    runner._import_before_fork(runner.JobSpec.from_config(cfg()), {})
    assert fake_rk45.warmed == 0
    runner._import_before_fork(runner.JobSpec.from_config(cfg(method="fake_poly")), {})
    assert fake_rk45.warmed == 1 and fake_rk45.bdf.warmed == 1
    monkeypatch.setenv("LFDBENCH_COMPILED_RK45", "0")
    runner._import_before_fork(runner.JobSpec.from_config(cfg(method="fake_poly")), {})
    assert fake_rk45.warmed == 1


def test_import_before_fork_loads_the_dtw_kernel_for_every_job(fakes, monkeypatch):
    """min_dtw_distance's compiled test (lfdbench._dtw) is loaded in the worker, once for
    all its forked jobs, whatever the method; a failing load fails no job."""
    import lfdbench

    warmed = []
    fake = SimpleNamespace(warm_up=lambda: warmed.append(1))
    monkeypatch.setitem(sys.modules, "lfdbench._dtw", fake)
    monkeypatch.setattr(lfdbench, "_dtw", fake, raising=False)
    monkeypatch.setattr(runner, "_drawn", [True])
    runner._import_before_fork(runner.JobSpec.from_config(cfg()), {})
    assert warmed == [1]
    fake.warm_up = lambda: 1 / 0
    runner._import_before_fork(runner.JobSpec.from_config(cfg()), {})


@pytest.mark.parametrize("kind", ["timeout", "cancelled"])
def test_a_job_slurm_stops_is_recorded_with_slurms_reason(fakes, job_dir, monkeypatch, kind):
    from contextlib import contextmanager

    from lfdbench import slurm

    @contextmanager
    def stopped_at_once():
        raise slurm.Stopped(kind, f"stopped by SLURM ({kind})", signal.SIGTERM)
        yield

    handed = []
    monkeypatch.setattr(slurm, "stop_signals", stopped_at_once)
    monkeypatch.setattr(slurm, "hand_back", handed.append)
    rec = run(cfg(timeout_s=30), job_dir)
    assert (rec["status"], rec["failure_kind"], rec["error"]) == \
        ("failed", kind, f"stopped by SLURM ({kind})")
    assert rec["exit_code"] == 1 and handed == [] and 0 <= rec["timings"]["total_s"] < 3600
    assert rec["task"]["display_name"] == "Fake task"


def test_a_preempted_job_is_handed_back_to_submitit(fakes, job_dir, monkeypatch):
    from contextlib import contextmanager

    from lfdbench import slurm

    stop = slurm.Stopped("preempted", "job was preempted by SLURM (SIGUSR2)", signal.SIGUSR2)

    @contextmanager
    def preempted():
        raise stop
        yield

    class Requeued(BaseException):
        pass

    def hand_back(s):
        assert s is stop
        raise Requeued

    monkeypatch.setattr(slurm, "stop_signals", preempted)
    monkeypatch.setattr(slurm, "hand_back", hand_back)
    with pytest.raises(Requeued):
        runner.run_job(cfg(timeout_s=30), job_dir)
    assert not (job_dir / "run.json").exists()


def test_a_stop_after_the_job_wrote_its_record_keeps_the_record(fakes, job_dir, monkeypatch):
    from contextlib import contextmanager

    from lfdbench import slurm

    @contextmanager
    def stopped_at_the_end():
        yield
        raise slurm.Stopped("cancelled", "too late", signal.SIGTERM)

    monkeypatch.setattr(slurm, "stop_signals", stopped_at_the_end)
    rec = run(cfg(timeout_s=30, figures=False), job_dir)
    assert rec["status"] == "ok" and rec["method"]["fit_info"]["main"]["pid"] != os.getpid()


def test_a_fit_failure_before_any_fit_records_its_diagnostics(fakes, job_dir):
    rec = run(cfg(outcome="load_fitfailed"), job_dir)
    assert (rec["failure_kind"], rec["error"], rec["exit_code"]) == \
        ("fit_failed:no_data", "the data would not load", 5)
    assert rec["method"]["fit_info"] == {"failure": {"tried": 2}}


def test_a_job_process_may_start_processes_of_its_own(fakes, job_dir):
    rec = run(cfg("mp_child", timeout_s=30, figures=False), job_dir)
    assert rec["status"] == "ok", rec["error"]
    assert rec["method"]["fit_info"]["main"]["mp_child_exit"] == 0


@pytest.mark.parametrize("figures", [True, False])
def test_a_forked_job_draws_the_warm_up_figure_in_the_parent_first(fakes, job_dir, monkeypatch,
                                                                   figures):
    """So that every forked job inherits the fonts and text caches (``_import_before_fork``)."""
    monkeypatch.setattr(runner, "_drawn", [])
    c = cfg(timeout_s=30, figures=figures, save_rollouts=False)
    rec = run(c, job_dir)
    assert rec["status"] == "ok" and runner._drawn == ([True] if figures else [])
    monkeypatch.setattr(runner, "_drawn", [])
    del c["figures"]
    run(c, Path(str(job_dir) + "2"))
    assert runner._drawn == [True]  # figures default to on


def test_a_job_past_its_time_limit_is_killed_at_once(fakes, job_dir, monkeypatch):
    """The job would write a file 2.5 s after it started: killed at its 0.5 s limit, it never
    does (a job left to run on while the parent waits for it would)."""
    late = Path(tempfile.mkdtemp()) / "late"
    monkeypatch.setenv("FAKE_LATE_FILE", str(late))
    rec = run(cfg("late_write", timeout_s=0.5), job_dir)
    assert rec["failure_kind"] == "timeout"
    time.sleep(3.0)
    assert not late.exists()


def test_a_schema_failure_drops_the_certificate_too(fakes, job_dir):
    """A record turned into a ContractError failure shows none of the run's results: no
    metrics, details, figures, nor the fit's certificate verdict."""
    rec = run(cfg("badinfo", outcome="wrongmetric"), job_dir)
    assert rec["failure_kind"] == "ContractError" and rec["certificate"] is None
    assert rec["figures"] is None and rec["metrics"] == {}


def test_a_finished_job_is_reused_without_running_it_again(fakes, job_dir):
    first = run(cfg(figures=False), job_dir)
    again = runner.run_job(cfg(figures=False), job_dir)
    assert again["_reused"] is True and again["finished"] == first["finished"]
    assert fakes["fit"] == [2]


def test_a_run_that_waited_for_the_lock_keeps_the_other_runs_failure(fakes, job_dir, monkeypatch):
    """retry_failed does not redo a failure that the run it waited for has just recorded."""
    from contextlib import contextmanager

    failed = run(cfg("raise", figures=False), job_dir)
    assert failed["status"] == "failed"

    @contextmanager
    def waited_lock(folder, on_wait=None):
        yield True

    monkeypatch.setattr(runner, "job_lock", waited_lock)
    again = runner.run_job(cfg("raise", figures=False, retry_failed=True), job_dir)
    assert again["_reused"] is True and again["finished"] == failed["finished"]
    assert fakes["fit"] == [2]


def test_a_corrupt_record_is_removed_before_the_job_runs(fakes, job_dir):
    """A job that then writes no record (its outputs failed) leaves no old record behind."""
    job_dir.mkdir(parents=True)
    (job_dir / "run.json").write_text("{ corrupt")
    with pytest.raises(OutputError):
        runner.run_job(cfg("outputerror"), job_dir)
    assert not (job_dir / "run.json").exists()


def test_a_record_that_cannot_be_removed_is_an_output_error(fakes, job_dir):
    (job_dir / "run.json").mkdir(parents=True)  # a folder in the record's place
    (job_dir / "run.json" / "x").write_text("x")
    with pytest.raises(OutputError) as err:
        runner.run_job(cfg(), job_dir)
    assert str(err.value).startswith(f"cannot write {job_dir / 'run.json'}: ")
    assert "fit" not in fakes


def test_a_job_run_outside_the_main_thread_runs_without_a_sigint_handler(fakes, job_dir,
                                                                         python_sigint):
    import threading

    out = {}
    job_dir.mkdir(parents=True)
    thread = threading.Thread(target=lambda: out.update(rec=runner.execute_job(
        cfg(figures=False), job_dir)))
    thread.start()
    thread.join(60)
    assert out["rec"]["status"] == "ok"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_task_may_return_its_figure_paths_as_a_tuple(fakes, job_dir):
    rec = run(cfg(outcome="tuplefigure"), job_dir)
    assert rec["figures"] == ["task.txt", "field.txt"] and "figures_error" not in rec


def test_a_full_disk_while_drawing_a_models_figure_names_its_folder(fakes, job_dir):
    with pytest.raises(OutputError) as err:
        runner.run_job(cfg("figure_enospc_nofile", sets=2), job_dir)
    assert str(err.value) == f"cannot write {job_dir / 'figures-set1'}: the disk is full"


def test_the_waiting_message_is_out_before_the_run_blocks_on_the_lock(fakes, monkeypatch):
    """Flushed at once even where stderr is block-buffered (a launcher's log file)."""
    raw = io.BytesIO()
    stream = io.TextIOWrapper(raw, encoding="utf-8", line_buffering=False)
    monkeypatch.setattr(sys, "stderr", stream)
    spec = runner.JobSpec.from_config(cfg())
    runner._say_waiting(spec, 5)
    assert raw.getvalue().decode() == (f"lfdbench: job {spec.id} is being run by another "
                                       "lfdbench process (pid 5); waiting for it to finish\n")


def test_a_forked_job_reports_its_stages(fakes, job_dir):
    """``on_stage`` reaches the job process as it is (lfdbench.progress reports through a file)."""
    log = Path(tempfile.mkdtemp()) / "stages"

    def on_stage(stage):
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()} {stage}\n")

    rec = run(cfg(timeout_s=30, figures=False), job_dir, on_stage=on_stage)
    lines = log.read_text().splitlines()
    assert [line.split(" ", 1)[1] for line in lines] == ["loading task", "fitting main",
                                                        "evaluating"]
    assert {line.split(" ", 1)[0] for line in lines} == \
        {str(rec["method"]["fit_info"]["main"]["pid"])}


def test_a_job_process_whose_parent_is_already_gone_ends_at_once():
    """_die_with_parent in a process whose parent is not the one named (it died before prctl
    took effect): the process exits with code 1 instead of running the job."""
    pid = os.fork()
    if pid == 0:  # the child, naming a pid that is not its parent
        try:
            runner._die_with_parent(os.getppid() + 10**6)
            os._exit(0)
        finally:
            os._exit(2)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 1
    pid = os.fork()
    if pid == 0:  # its real parent: it goes on
        try:
            runner._die_with_parent(os.getppid())
            os._exit(0)
        finally:
            os._exit(2)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_import_before_fork_imports_the_jobs_plugins_in_the_parent(monkeypatch):
    """Each forked job then inherits them: the method's and the task's modules are imported
    (a plugin that fails to load is left for the job to record)."""
    import uuid

    folder = Path(tempfile.mkdtemp())
    names = {kind: f"lazy_{kind}_{uuid.uuid4().hex}" for kind in ("method", "task")}
    for module in names.values():
        (folder / f"{module}.py").write_text("LOADED = True\n")
    monkeypatch.syspath_prepend(str(folder))

    def plugins(kind):
        return {"lazy": registry.PluginInfo(kind, "lazy", f"{names[kind]}:Missing",
                                            "entry point (test)")}

    monkeypatch.setattr(registry, "_plugins", plugins)
    registry._load_entry_point.cache_clear()
    monkeypatch.setattr(runner, "_drawn", [True])
    spec = runner.JobSpec(cfg={"method": {"name": "lazy"}, "task": {"name": "lazy"}},
                          hash="0" * 10, task_id=None, id="lazy__lazy__0")
    try:
        runner._import_before_fork(spec, {"figures": False})
        assert all(sys.modules[m].LOADED for m in names.values())
    finally:
        for m in names.values():
            sys.modules.pop(m, None)
        registry._load_entry_point.cache_clear()


def test_a_sweep_worker_freezes_what_it_imported_before_forking(fakes, monkeypatch):
    # gc.freeze after the imports: the garbage collector's full passes (joblib runs one after
    # every job) skip them; frozen again only once new modules came in
    import gc

    monkeypatch.setattr(runner, "_drawn", [True])
    monkeypatch.setattr(runner, "_frozen_at", [0])
    frozen = []
    monkeypatch.setattr(gc, "freeze", lambda: frozen.append(len(sys.modules)))
    spec = runner.JobSpec.from_config(cfg())
    runner._import_before_fork(spec, {})
    assert frozen == [len(sys.modules)]
    runner._import_before_fork(spec, {})  # nothing new imported: not frozen again
    assert len(frozen) == 1
    monkeypatch.setitem(sys.modules, "lfdbench_test_new_module", object())
    runner._import_before_fork(spec, {})
    assert len(frozen) == 2


def test_the_record_names_the_blas_kernels_the_fit_ran_on(monkeypatch):
    # OpenBLAS chooses its kernel set per CPU (or from $OPENBLAS_CORETYPE), and SEDS's and
    # CLF-DM's fits depend on it: the environment says which one each library runs
    import numpy as np  # noqa: F401  (loads numpy's OpenBLAS)
    import scipy.linalg  # noqa: F401  (and scipy's)

    from lfdbench.records import blas_info

    monkeypatch.setenv("OPENBLAS_CORETYPE", "Haswell")
    info = blas_info()
    assert info["OPENBLAS_CORETYPE"] == "Haswell"
    assert info["libraries"], "numpy's BLAS is loaded"
    for lib in info["libraries"]:
        assert sorted(lib) == ["api", "architecture", "library", "version"]
        assert lib["api"] and lib["library"]
    assert "blas" in environment_info() and json.dumps(environment_info())


def test_the_record_names_the_blas_libraries_loaded_during_the_job(monkeypatch, job_dir):
    # the environment is gathered once per process, before any job; a library a plugin loads
    # during its fit (SCS's own OpenBLAS) is listed by the record the job writes at its end
    later = {"OPENBLAS_CORETYPE": None,
             "libraries": [{"api": "openblas", "version": "0.3.15", "architecture": "Haswell",
                            "library": "libopenblas-loaded-by-a-plugin.so"}]}
    environment_info()
    monkeypatch.setattr(runner, "blas_info", lambda: later)
    rec = run(cfg(), job_dir)
    assert rec["environment"]["blas"] == later
    assert environment_info()["blas"] != later  # the process-wide copy is left alone
