"""Job identity and reuse (lfdbench/runner.py, issue #20).

Every setting of the composed default config either moves ``job_hash`` or is declared
execution-only in ``runner.EXECUTION_KEYS``; ``force`` and ``retry_failed`` really rerun; a
record is never reused for another integrator.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from lfdbench import registry, runner
from lfdbench.configs import register_plugin_configs

REPO = Path(__file__).resolve().parents[1]
# method/<name> and task/<name> configs are generated from the plugins' constructors
register_plugin_configs()
METHODS = sorted(registry.loadable("method"))
TASKS = sorted(registry.loadable("task"))
assert {"clfdm", "cvfp", "dmp", "seds", "vfp"} <= set(METHODS) and {"iiwa", "lasa"} <= set(TASKS)


def composed(method: str, task: str) -> dict:
    """The job config a run gets: Hydra composition of conf/ (hydra node dropped, resolved)."""
    from hydra import compose, initialize_config_dir

    import lfdbench.app  # noqa: F401  (registers the config's resolvers: lfd_job_id, ...)

    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        cfg = compose(config_name="config", overrides=[f"method={method}", f"task={task}"])
    return OmegaConf.to_container(cfg, resolve=True)


def leaves(node, prefix=()):
    """Paths of every leaf (lists count as one setting)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaves(v, prefix + (k,))
    else:
        yield prefix


def changed(value):
    """A different value of the same kind."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 1.5 + 0.125
    if isinstance(value, str):
        return value + "_other"
    if value is None:
        return 0.5
    if isinstance(value, list):
        return value[:-1] + [changed(value[-1])] if value else [1]
    raise TypeError(f"no change rule for {value!r}")


def set_path(cfg, path, value):
    node = cfg
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


def get_path(cfg, path):
    node = cfg
    for k in path:
        node = node[k]
    return node


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("method", METHODS)
def test_every_setting_moves_the_hash_or_is_declared_execution_only(method, task):
    cfg = composed(method, task)
    base = runner.job_hash(cfg)
    assert set(cfg) <= set(runner.IDENTITY_KEYS) | set(runner.EXECUTION_KEYS), \
        f"top-level settings neither identity nor execution: " \
        f"{sorted(set(cfg) - set(runner.IDENTITY_KEYS) - set(runner.EXECUTION_KEYS))}"
    unclassified = []
    for path in leaves(cfg):
        other = copy.deepcopy(cfg)
        set_path(other, path, changed(get_path(cfg, path)))
        moved = runner.job_hash(other) != base
        execution_only = path[0] in runner.EXECUTION_KEYS
        if execution_only:
            assert not moved, f"{'.'.join(path)} is declared execution-only but moves the hash"
        elif not moved:
            unclassified.append(".".join(path))
    assert not unclassified, f"settings that change results but not the job hash: {unclassified}"


def test_an_added_parameter_at_its_declared_default_leaves_the_identity_unchanged():
    cfg = composed("cvfp", "lasa")
    added = {"tube_radius": None, "lyapunov": None, "lyapunov_rate": 0.01}
    assert registry.get_class("method", "cvfp").added_params == added
    for key, default in added.items():
        assert cfg["method"][key] == default
    before = copy.deepcopy(cfg)
    for key in added:
        del before["method"][key]  # a config from before the parameters existed
    assert runner.job_id(before) == runner.job_id(cfg)
    for key, other in (("tube_radius", 2.0), ("tube_radius", 0.0),  # 0.0 == None in theory
                       ("lyapunov", "identity"), ("lyapunov_rate", 0.1)):
        changed_cfg = copy.deepcopy(cfg)
        changed_cfg["method"][key] = other
        assert runner.job_hash(changed_cfg) != runner.job_hash(cfg)


def test_every_committed_record_reproduces_its_id_and_hash():
    """A rerun of a published experiment finds its records (same folders, reused)."""
    import json

    records = sorted((Path(__file__).parents[1] / "results").glob("*/*/run.json"))
    assert len(records) > 400
    wrong = []
    for path in records:
        rec = json.loads(path.read_text())
        spec = runner.JobSpec.from_config(rec["config"])
        if (spec.id, spec.hash) != (rec["job_id"], rec["job_hash"]) or \
                path.parent.name != rec["job_id"]:
            wrong.append(f"{path.parent.parent.name}/{path.parent.name}: {spec.id}")
    assert not wrong, wrong[:5]


def test_every_integrator_setting_is_in_the_identity():
    cfg = composed("vfp", "lasa")
    assert set(cfg["integrator"]) == {"method", "rtol", "atol", "windows", "max_evals",
                                      "fallback", "fallback_max_evals", "fallback_tol_factor"}
    ids = {runner.job_id(cfg)}
    for key in cfg["integrator"]:
        other = copy.deepcopy(cfg)
        other["integrator"][key] = changed(cfg["integrator"][key])
        ids.add(runner.job_id(other))
    assert len(ids) == 1 + len(cfg["integrator"])


def test_execution_keys_are_real_settings():
    cfg = composed("vfp", "lasa")
    assert set(runner.EXECUTION_KEYS) <= set(cfg)
    assert not set(runner.EXECUTION_KEYS) & set(runner.IDENTITY_KEYS)


# -- reuse and rerun ---------------------------------------------------------------------------
@pytest.fixture
def counted(monkeypatch):
    """Replace the job body by a quick one that writes a real record and counts its runs;
    ``status`` says what the next run records."""
    state = {"runs": 0, "status": "ok"}

    def fake_execute(job_cfg, job_dir, *, on_stage=None):
        import time

        state["runs"] += 1
        rec = runner._base_record(job_cfg)
        rec["status"] = state["status"]
        if state["status"] == "failed":
            rec.update(failure_kind="exception", error="deliberate")
        rec["metrics"] = {"run": state["runs"]}
        return runner._finish(rec, Path(job_dir), time.time())

    monkeypatch.setattr(runner, "execute_job", fake_execute)
    return state


def _cfg(**extra):
    cfg = composed("vfp", "lasa")
    cfg.update(timeout_s=0, figures=False, save_rollouts=False, **extra)
    return cfg


def test_a_finished_job_is_reused(counted, tmp_path):
    cfg = _cfg()
    first = runner.run_job(cfg, tmp_path / "job")
    again = runner.run_job(cfg, tmp_path / "job")
    assert counted["runs"] == 1 and again.get("_reused") is True
    assert again["metrics"] == first["metrics"] == {"run": 1}


def test_force_reruns_a_finished_job(counted, tmp_path):
    runner.run_job(_cfg(), tmp_path / "job")
    rec = runner.run_job(_cfg(force=True), tmp_path / "job")
    assert counted["runs"] == 2 and not rec.get("_reused")
    assert rec["metrics"] == {"run": 2}


def test_retry_failed_reruns_a_failed_job_and_only_a_failed_one(counted, tmp_path):
    counted["status"] = "failed"
    runner.run_job(_cfg(), tmp_path / "job")
    # without retry_failed a failed record is final
    assert runner.run_job(_cfg(), tmp_path / "job")["_reused"] is True
    assert counted["runs"] == 1
    counted["status"] = "ok"
    rec = runner.run_job(_cfg(retry_failed=True), tmp_path / "job")
    assert counted["runs"] == 2 and rec["status"] == "ok" and not rec.get("_reused")
    # an ok record is not rerun by retry_failed
    rec = runner.run_job(_cfg(retry_failed=True), tmp_path / "job")
    assert counted["runs"] == 2 and rec["_reused"] is True


def test_a_record_is_not_reused_for_another_integrator(counted, tmp_path):
    cfg = _cfg()
    runner.run_job(cfg, tmp_path / "job")
    for key, value in (("rtol", 1e-8), ("method", "DOP853"), ("max_evals", 20000),
                       ("fallback", "none")):
        other = copy.deepcopy(cfg)
        other["integrator"][key] = value
        before = counted["runs"]
        rec = runner.run_job(other, tmp_path / "job")  # same folder, other integrator
        assert counted["runs"] == before + 1 and not rec.get("_reused"), key
        assert rec["job_hash"] == runner.job_hash(other) != runner.job_hash(cfg)


def test_real_job_rerun_with_toy_plugin(toy_plugin, tmp_path):
    """End to end with a real fit and evaluation (toy linear field, short horizon): reuse, a
    different integrator reruns, retry_failed reruns a failed job."""
    cfg = _cfg()
    cfg["method"] = {"name": "toy_linear", "ridge": 0.0}
    cfg["task"]["horizon_factor"] = 1.0
    job = tmp_path / "real"
    first = runner.run_job(cfg, job)
    assert first["status"] == "ok", first.get("error")
    assert runner.run_job(cfg, job)["_reused"] is True
    other = copy.deepcopy(cfg)
    other["integrator"]["rtol"] = 1e-4
    rec = runner.run_job(other, job)
    assert not rec.get("_reused") and rec["integrator"]["rtol"] == 1e-4
    bad = copy.deepcopy(cfg)
    bad["task"]["shape"] = "NoSuchShape"
    failed = runner.run_job(bad, tmp_path / "bad")
    assert failed["status"] == "failed"
    assert runner.run_job(bad, tmp_path / "bad")["_reused"] is True
    retried = runner.run_job({**bad, "retry_failed": True}, tmp_path / "bad")
    assert not retried.get("_reused") and retried["status"] == "failed"
