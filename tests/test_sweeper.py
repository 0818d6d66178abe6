"""lfdbench's sweeper (``hydra/sweeper=lfdbench``): Hydra's basic sweeper without its second
composition of jobs that :func:`lfdbench.validate.check_sweep` has already checked."""

import sys
import textwrap
from types import SimpleNamespace

import pytest

from conftest import FAST_TASK, run_cli

_COUNTING_CLI = textwrap.dedent("""
    import sys
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.plugins.sweeper import Sweeper

    calls = {"compose": 0, "validate": 0}
    compose = ConfigLoaderImpl.load_sweep_config
    validate = Sweeper.validate_batch_is_legal

    def counting_compose(self, *args, **kwargs):
        calls["compose"] += 1
        return compose(self, *args, **kwargs)

    def counting_validate(self, batch):
        calls["validate"] += len(batch)
        return validate(self, batch)

    ConfigLoaderImpl.load_sweep_config = counting_compose
    Sweeper.validate_batch_is_legal = counting_validate
    from lfdbench.cli import main
    try:
        code = main(sys.argv[1:])
    finally:
        print("CALLS", calls["compose"], calls["validate"])
    sys.exit(code)
""")


def _calls(out) -> tuple[int, int]:
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("CALLS")][-1]
    compose, validate = map(int, line.split()[1:])
    return compose, validate


def test_checked_jobs_are_not_composed_again_and_basic_does_it(toy_plugin, tmp_path):
    script = tmp_path / "counting_cli.py"
    script.write_text(_COUNTING_CLI)
    grid = ["-m", "method=toy_faulty", "method.rate=1.0,1.5,2.0", f"output_root={tmp_path}",
            *FAST_TASK, "hydra/launcher=basic"]
    import subprocess

    def run(*extra):
        return subprocess.run([sys.executable, str(script), *grid, *extra], cwd=tmp_path,
                              capture_output=True, text=True, timeout=300)

    ours = run("name=ours")
    assert ours.returncode == 0, ours.stderr[-3000:]
    basic = run("name=basic", "hydra/sweeper=basic")
    assert basic.returncode == 0, basic.stderr[-3000:]
    # Hydra's basic sweeper composes each of the 3 jobs once more to check the batch
    compose_ours, validated_ours = _calls(ours)
    compose_basic, validated_basic = _calls(basic)
    assert validated_basic == 3 and compose_basic - compose_ours == 3
    assert validated_ours == 0
    # and the sweeps are the same jobs with the same records
    from lfdbench.records import read_run_record

    def metrics(name):
        recs = [read_run_record(p) for p in (tmp_path / name).glob("*/run.json")]
        return sorted((r["job_id"], r["status"], r["metrics"]["TrainingTrajectoryError"])
                      for r in recs)

    assert len(metrics("ours")) == 3 and metrics("ours") == metrics("basic")


def test_a_batch_check_sweep_did_not_pass_is_composed_as_hydra_does():
    from hydra_plugins.lfdbench_launcher.sweeper import CheckedSweeper

    from lfdbench import validate

    composed = []
    loader = SimpleNamespace(load_sweep_config=lambda master_config, sweep_overrides:
                             composed.append(tuple(sweep_overrides)))
    sweeper = CheckedSweeper()
    sweeper.hydra_context, sweeper.config = SimpleNamespace(config_loader=loader), {}
    validate._CHECKED_JOBS.clear()
    validate._CHECKED_JOBS.add(("method=vfp", "task.shape=Angle"))
    try:
        sweeper._basic.validate_batch_is_legal([["method=vfp", "task.shape=Angle"]])
        assert composed == []  # checked by check_sweep: not composed again
        batch = [["method=vfp", "task.shape=Angle"], ["method=dmp", "task.shape=Angle"]]
        sweeper._basic.validate_batch_is_legal(batch)  # one job unchecked: the whole batch
        assert composed == [tuple(job) for job in batch]
        assert not validate.sweep_jobs_checked([])
    finally:
        validate._CHECKED_JOBS.clear()


def test_a_bad_sweep_value_is_still_one_clear_error(tmp_path):
    out = run_cli(["-m", "method=vfp", "task.shape=Angle,Anlge", f"output_root={tmp_path}",
                   "name=bad", *FAST_TASK], cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "did you mean 'Angle'" in out.stderr
    assert not (tmp_path / "bad").exists()
