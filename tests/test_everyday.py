"""The newcomer's first hour and the everyday loop (issue #12): help, checks before a sweep,
progress, Ctrl-C, default folder names, the Python API (the README example), reports,
publishing, keyed explanations."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from conftest import FAST_TASK, REPO, run_cli


def _tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


# -- help ----------------------------------------------------------------------------------
@pytest.mark.parametrize("args", [["--help"], ["help"], ["-h"]])
def test_help_lists_commands_and_config_groups(args, tmp_path):
    out = run_cli(args, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    for word in ("list", "report", "check-method", "check-task", "index", "publish",
                 "--hydra-help"):
        assert word in out.stdout, word
    for name in ("cvfp", "vfp", "dmp", "seds", "clfdm", "lasa", "iiwa"):
        assert re.search(rf"^\s+{name}\s+\S", out.stdout, re.M), name
    assert "contracting polynomial" in out.stdout  # one-line descriptions


def test_help_shows_third_party_plugins(toy_plugin, tmp_path):
    out = run_cli(["help"], cwd=tmp_path)
    assert out.returncode == 0 and "toy_faulty" in out.stdout and "entry point" in out.stdout


def test_hydra_help_is_still_reachable(tmp_path):
    out = run_cli(["--hydra-help"], cwd=tmp_path)
    assert out.returncode == 0 and "Hydra" in out.stdout and "--cfg" in out.stdout


# -- every job checked before any starts ------------------------------------------------------
@pytest.mark.parametrize("bad, expect", [
    (["task.shape=Angle,Anlge"], "did you mean 'Angle'?"),
    (["method.degree=3,abc"], "method.degree must be an integer >= 0, got 'abc'"),
    (["method=vfp,cvfpp"], "unknown method 'cvfpp'; did you mean 'cvfp'?"),
    (["method.degre=3,5"], "has no parameter 'degre'; did you mean 'degree'?"),
    (["timeout_s=-1"], "timeout_s must be a number of seconds"),
    (["integrator.rtl=1e-3"], "integrator has no setting 'rtl'; did you mean 'rtol'?"),
])
def test_a_misspelled_sweep_value_exits_2_before_any_job_runs(bad, expect, tmp_path):
    args = ["-m", "method=vfp,dmp", "task.shape=Angle", *FAST_TASK, f"output_root={tmp_path}/out",
            "name=typo"]
    args = [a for a in args if not any(a.split("=")[0] == b.split("=")[0] for b in bad)] + bad
    out = run_cli(args, cwd=tmp_path)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert expect in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and "Launching" not in out.stderr + out.stdout
    assert not (tmp_path / "out").exists(), _tree(tmp_path / "out")  # not even the sweep folder
    assert list(tmp_path.iterdir()) == []


def test_unknown_keys_in_an_experiment_yaml_are_errors(tmp_path):
    conf = tmp_path / "conf" / "experiment"
    conf.mkdir(parents=True)
    (conf / "bad.yaml").write_text("# @package _global_\nsed: 7\ntimeout: 5\nmetod: cvfp\n"
                                   "name: bad\nhydra:\n  mode: MULTIRUN\n  sweeper:\n"
                                   "    params:\n      method: vfp,dmp\n")
    out = run_cli(["+experiment=bad", f"hydra.searchpath=[file://{tmp_path / 'conf'}]",
                   f"output_root={tmp_path}/out", *FAST_TASK], cwd=tmp_path)
    assert out.returncode == 2, (out.stdout, out.stderr)
    for line in ("unknown config key 'sed'; did you mean 'seed'?",
                 "unknown config key 'timeout'; did you mean 'timeout_s'?",
                 "unknown config key 'metod'; did you mean 'method'?"):
        assert line in out.stderr, out.stderr
    assert len([ln for ln in out.stderr.splitlines() if "unknown config key 'sed'" in ln]) == 1
    assert not (tmp_path / "out").exists()


def test_a_misspelled_single_run_writes_nothing(tmp_path):
    out = run_cli(["task.shape=Anlge", f"output_root={tmp_path}/out"], cwd=tmp_path)
    assert out.returncode == 2 and "did you mean 'Angle'?" in out.stderr
    assert not (tmp_path / "out").exists()


def test_check_sweep_unit(tmp_path):
    from lfdbench.validate import InvalidJobsError, check_jobs, job_problems

    good = {"method": {"name": "vfp"}, "task": {"name": "lasa", "shape": "Angle"}, "seed": 0}
    assert job_problems(good) == []
    bad = dict(good, seed="x", figures="yes", task={"name": "lasa", "shape": "Anlge"})
    with pytest.raises(InvalidJobsError) as err:
        check_jobs([bad, bad])
    assert err.value.exit_code == 2 and len(err.value.problems) == 3  # each problem once


# -- default folder names ------------------------------------------------------------------------
def test_single_runs_and_sweeps_get_folders_of_their_own(tmp_path):
    out = run_cli(["method=dmp", *FAST_TASK], cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert list((tmp_path / "outputs" / "dmp__lasa_Angle-v2").glob("*/run.json"))
    out = run_cli(["-m", "method=dmp", *FAST_TASK], cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert list((tmp_path / "outputs" / "sweep").glob("*/run.json"))
    # the plain-line progress of a log, and the end-of-sweep summary
    assert "[1 of 1] dmp on lasa/Angle-v2: ok" in out.stdout
    assert re.search(r"sweep sweep: 1 of 1 jobs finished \(ok 1, failed 0\) in .* wall; tables in "
                     r".*outputs/sweep/", out.stdout), out.stdout


# -- progress ---------------------------------------------------------------------------------
def test_stages_reach_the_sweep_folder_from_the_forked_job(tmp_path):
    from lfdbench import progress, runner

    seen = []
    status = tmp_path / progress.STATUS_DIR / "job.json"

    def on_stage(stage):  # runs in the forked child: it can only talk through the file
        progress.write_status(status, job="job", label="dmp on lasa", stage=stage,
                              started=time.time())
        seen.append(stage)

    cfg = {"method": {"name": "dmp"}, "task": {"name": "lasa", "horizon_factor": 3},
           "figures": False, "timeout_s": 60}
    before = {}

    def watch():
        while "rec" not in before:
            for r in progress.read_running(tmp_path):
                before.setdefault("stages", set()).add(r["stage"])
            time.sleep(0.01)

    import threading

    t = threading.Thread(target=watch)
    t.start()
    try:
        rec = runner.run_job(cfg, tmp_path / "job", on_stage=on_stage)
    finally:
        before["rec"] = True
        t.join()
    assert rec["status"] == "ok"
    assert seen == []  # the callback ran in the child, not here
    stages = before.get("stages", set())
    assert any(s.startswith(("fitting", "evaluating")) for s in stages), stages


def test_monitor_counts_eta_and_summary(tmp_path):
    from lfdbench import progress

    mon = progress.SweepMonitor(tmp_path, 4, name="grid", live=False)
    progress.append_finished(tmp_path, {"job": "a", "label": "x", "status": "ok", "seconds": 2.0})
    progress.append_finished(tmp_path, {"job": "b", "label": "y", "status": "failed",
                                        "kind": "exception", "seconds": 4.0})
    progress.write_status(progress.status_file(tmp_path, "c"), job="c", label="z", stage="fitting",
                          started=time.time())
    c = mon.counts()
    assert (c["done"], c["ok"], c["failed"], c["running"]) == (2, 1, 1, 1)
    assert 0 < mon.eta() <= 6.0
    assert "2 of 4 jobs finished (ok 1, failed 1)" in mon.summary(tmp_path)
    # the live display renders (rich), with a line per running job
    from rich.console import Console

    console = Console(file=open(os.devnull, "w"), width=120, record=True)
    console.print(mon._renderable())
    text = console.export_text()
    assert "2/4 done" in text and "z: fitting" in text and "failed 1" in text


def test_progress_bar_reports_through_the_job_stage(capsys):
    from lfdbench import progress, progress_bar

    stages, notes = [], []
    progress.set_reporter(stages.append, notes.append)
    try:
        assert list(progress_bar(range(4), description="building", note="what and where")) == \
            [0, 1, 2, 3]
    finally:
        progress.set_reporter(None, None)
    assert notes == ["what and where"] and stages[-1].startswith("building 100%")
    list(progress_bar(range(3), description="plain"))  # no job, no terminal: plain lines
    assert "plain: 3/3 (100%)" in capsys.readouterr().err


def test_ctrl_c_stops_a_sweep_with_one_line_and_resumes(tmp_path):
    args = [sys.executable, "-m", "lfdbench.cli", "-m", "method=vfp,dmp",
            "task.shape=Angle,GShape,JShape", f"output_root={tmp_path}", "name=int", *FAST_TASK]
    # as from a terminal: SIGINT at its default (a shell running this suite in the background
    # leaves it ignored, and an ignored SIGINT is inherited, so Ctrl-C would never arrive)
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env=os.environ.copy(),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    sweep = tmp_path / "int"
    deadline = time.time() + 180
    while time.time() < deadline and len(list(sweep.glob("*/run.json"))) < 1:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole group
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert re.fullmatch(r"interrupted: \d of 6 jobs finished; run the same command again to "
                        r"resume", lines[-1]), err
    assert len([ln for ln in lines if "interrupted" in ln]) == 1
    # nothing half-written: every record is complete, no temp files, no status left
    from lfdbench.records import read_run_record

    done = list(sweep.glob("*/run.json"))
    for path in done:
        assert read_run_record(path)["complete"]
    assert not list(sweep.rglob("*.tmp")) and not (sweep / ".lfdbench_status").exists()
    again = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    reused = [ln for ln in again.stdout.splitlines() if ln.startswith("[") and ", reused," in ln]
    assert len(reused) == len(done) and len(list(sweep.glob("*/run.json"))) == 6


# -- the Python API: the README's example runs --------------------------------------------------
def _readme_api_example() -> str:
    text = (REPO / "README.md").read_text()
    m = re.search(r"## Python API\n.*?```python\n(.*?)```", text, re.S)
    assert m, "README.md has no Python API example"
    return m.group(1)


def test_readme_api_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(_readme_api_example(), "README.md (Python API)", "exec"), scope)
    rec, df = scope["rec"], scope["df"]
    assert rec["status"] == "ok" and Path(rec["path"], "run.json").is_file()
    assert len(df) == 4 and set(df.status) == {"ok"}
    assert isinstance(scope["runs"], pd.DataFrame) and len(scope["runs"]) == 4
    record, models, rollouts = scope["record"], scope["models"], scope["rollouts"]
    assert record["status"] == "ok" and len(models) == 1 and rollouts
    assert (tmp_path / "outputs" / "api_grid" / "index.html").is_file()
    # the API and the CLI name the same job the same way (and reuse it)
    out = run_cli(["-m", "method=dmp", "task.shape=Angle", *FAST_TASK,
                   "output_root=outputs", "name=api_grid"], cwd=tmp_path)
    assert out.returncode == 0 and "reused" in out.stdout, out.stdout + out.stderr


def test_api_rejects_a_bad_grid_before_running(tmp_path):
    import lfdbench
    from lfdbench import ConfigError

    with pytest.raises(ConfigError, match="did you mean 'Angle'"):
        lfdbench.sweep({"method": ["dmp"], "task.shape": ["Angle", "Anlge"]}, out=tmp_path / "g")
    with pytest.raises(ConfigError, match="did you mean 'dmp'"):
        lfdbench.run(method="dmpp", out=tmp_path / "r")
    assert not (tmp_path / "g").exists() and not (tmp_path / "r").exists()


# -- reports --------------------------------------------------------------------------------------
def test_report_on_an_empty_folder_is_an_error(tmp_path):
    (tmp_path / "empty").mkdir()
    out = run_cli(["report", str(tmp_path / "empty")], cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "no run records" in out.stderr
    assert not (tmp_path / "empty" / "runs.csv").exists()


def test_a_parent_of_several_sweeps_labels_runs_by_sweep_never_by_hash(tmp_path):
    import lfdbench.api as lb
    from lfdbench.report import write_report

    for name in ("first", "second"):
        lb.sweep({"method": ["dmp"]}, **{"task.horizon_factor": 3}, figures=False,
                 out=tmp_path / "all" / name, report=False)
    lb.sweep({"method": ["dmp"], "method.n_basis": [10]}, **{"task.horizon_factor": 3},
             figures=False, out=tmp_path / "all" / "third", report=False)
    write_report(tmp_path / "all")
    table = (tmp_path / "all" / "table1_lasa_Angle-v2.md").read_text()
    head = table.splitlines()[[i for i, ln in enumerate(table.splitlines())
                               if ln.startswith("| metric")][0]]
    assert "DMP (first, n_basis=25)" in head and "DMP (second, n_basis=25)" in head
    assert "DMP (third, n_basis=10)" in head
    assert not re.search(r"\([0-9a-f]{10}\)", table)


def test_explanations_keyed_with_conditions_and_machine(tmp_path):
    import yaml

    from lfdbench.report import _explanations

    raw = pd.DataFrame({"A Δ": [-30.0, -10.0, 40.0], "B Δ": [-26.0, 12.0, None]},
                       index=["TrainingTime", "GridDTWD", "Speed"])
    path = tmp_path / "explanations.yaml"
    path.write_text(yaml.safe_dump({
        "*/TrainingTime": {"text": "timed on {machine}", "when": "lower", "always": True},
        "*/GridDTWD": {"text": "ours is lower", "when": "lower", "always": True},
        "A/Speed": "plain text, over 25 % only"}))
    recs = [{"environment": {"processor": "CPU-X", "cpu_count": 2}}]
    text = _explanations(raw, path, recs)
    assert "**A, TrainingTime** (-30%): timed on 2-core CPU-X" in text
    assert "**B, TrainingTime** (-26%): timed on 2-core CPU-X" in text
    assert "**A, GridDTWD** (-10%): ours is lower" in text  # always: shown under 25 % too
    assert "B, GridDTWD" not in text  # its sign does not match `when`, and it is small
    assert "**A, Speed** (+40%): plain text" in text
    # a timing that moves from -30 % to -20 % keeps its explanation
    raw2 = raw.copy()
    raw2.loc["TrainingTime", "A Δ"] = -20.0
    assert "**A, TrainingTime** (-20%): timed on 2-core CPU-X" in _explanations(raw2, path, recs)


def test_publish_copies_runs_into_results_and_reports(tmp_path):
    import lfdbench.api as lb

    lb.sweep({"method": ["dmp"]}, **{"task.horizon_factor": 3}, figures=False,
             out=tmp_path / "outputs" / "exp")
    dest = tmp_path / "results" / "exp"
    dest.mkdir(parents=True)
    (dest / "explanations.yaml").write_text("_notes: kept\n")
    out = run_cli(["publish", str(tmp_path / "outputs" / "exp"), str(dest)], cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert len(list(dest.glob("*/run.json"))) == 1
    assert (dest / "explanations.yaml").read_text() == "_notes: kept\n"
    assert (dest / "index.html").is_file() and (dest / "table1_lasa_Angle-v2.md").is_file()
    assert (tmp_path / "results" / "README.md").is_file()
    assert "exp/index.html" in (tmp_path / "results" / "index.html").read_text()
    assert json.loads((dest / ".lfdbench_sweep.json").read_text())["published_from"]


def test_reproduce_script_writes_to_outputs_by_default():
    text = (REPO / "scripts" / "reproduce_table1.sh").read_text()
    assert "output_root=outputs" in text and "lfdbench publish" in text
    assert re.search(r"publish outputs/paper_table1 results/paper_table1", text)


def test_the_check_before_a_sweep_catches_every_bad_value_a_job_would_record():
    """Parity with the job's own checks (tests/test_bad_input.py BAD_VALUES)."""
    from test_bad_input import BAD_VALUES, _job

    from lfdbench.validate import job_problems

    for where, value, message in BAD_VALUES:
        problems = job_problems(_job(where, value))
        assert any(re.search(message, p) for p in problems), (where, value, problems)


@pytest.mark.parametrize("experiment", ["paper_fig_dtwd", "iiwa_fig6", "paper_table1"])
def test_the_quick_job_composition_equals_hydras(experiment):
    """The check shares one composition per group choice; each job equals Hydra's own."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from lfdbench import app  # noqa: F401  (plugin configs, resolvers)
    from lfdbench.validate import sweep_job_configs

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module("lfdbench.conf", version_base="1.3"):
            cfg = compose("config", overrides=[f"+experiment={experiment}", "seed=3",
                                               "integrator.rtol=1e-5"], return_hydra_config=True)
            quick, problems, n = sweep_job_configs(cfg)
            exact, problems_exact, n_exact = sweep_job_configs(cfg, exact=True)
    finally:
        GlobalHydra.instance().clear()
    assert problems == problems_exact == [] and n == n_exact == len(quick) > 1
    assert quick == exact
    assert {j["seed"] for j in quick} == {3} and {j["integrator"]["rtol"] for j in quick} == {1e-5}
