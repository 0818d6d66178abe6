"""Job identity and reuse (lfdbench/runner.py, issue #20).

Every setting of the composed default config either moves ``job_hash`` or is declared
execution-only in ``runner.EXECUTION_KEYS``; ``force`` and ``retry_failed`` really rerun; a
record is never reused for another integrator. The unit tests at the end pin the helpers'
contracts one by one (written for the survivors of the runner.py mutation run, tests/MUTATIONS.md).
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from lfdbench import registry, runner
from lfdbench.configs import register_plugin_configs
from lfdbench.errors import ConfigError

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


def test_a_task_parameter_added_at_its_default_leaves_the_identity_unchanged(monkeypatch):
    """``added_params`` holds for tasks as for methods: a config from before the parameter
    existed and one with it at its declared default share hash and folder. LASA's
    ``divergence_factor`` plays the added parameter: "before" its generated config lacks it."""
    from lfdbench import configs

    lasa = registry.get_class("task", "lasa")
    cfg = composed("vfp", "lasa")
    assert cfg["task"]["divergence_factor"] == 1e3 and not lasa.added_params
    real = configs.config_node

    def before_it_existed(kind, cls):
        node = real(kind, cls)
        if cls is lasa:
            del node["divergence_factor"]
        return node

    before = copy.deepcopy(cfg)
    del before["task"]["divergence_factor"]
    monkeypatch.setattr(configs, "config_node", before_it_existed)
    published = (runner.job_id(before), runner.job_hash(before))
    monkeypatch.setattr(configs, "config_node", real)
    monkeypatch.setattr(lasa, "added_params", {"divergence_factor": 1e3})
    assert (runner.job_id(cfg), runner.job_hash(cfg)) == published
    other = copy.deepcopy(cfg)
    other["task"]["divergence_factor"] = 1e4
    assert runner.job_hash(other) != published[1]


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
    ``status`` (and ``failure_kind``, for a failure) says what the next run records."""
    state = {"runs": 0, "status": "ok", "failure_kind": "exception"}

    def fake_execute(job_cfg, job_dir, *, on_stage=None):
        import time

        state["runs"] += 1
        rec = runner._base_record(job_cfg)
        rec["status"] = state["status"]
        if state["status"] == "failed":
            rec.update(failure_kind=state["failure_kind"], error="deliberate")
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


def test_without_force_and_retry_failed_keys_a_record_is_reused(counted, tmp_path):
    """Both settings default to false where a config leaves them out (the Python API): a
    finished record is reused, a failed one is final."""
    cfg = _cfg()
    del cfg["force"], cfg["retry_failed"]
    runner.run_job(cfg, tmp_path / "ok")
    assert runner.run_job(cfg, tmp_path / "ok")["_reused"] is True
    counted["status"] = "failed"
    runner.run_job(cfg, tmp_path / "failed")
    assert runner.run_job(cfg, tmp_path / "failed")["_reused"] is True
    assert runner.reusable_record(cfg, tmp_path / "failed")["status"] == "failed"
    assert counted["runs"] == 2


@pytest.mark.parametrize("kind", ["OutputError", "cancelled"])
def test_an_output_error_or_cancelled_record_is_redone_without_retry_failed(counted, tmp_path,
                                                                           kind):
    """Neither is the job's result (an old-style failure to write, a job SLURM cancelled), so a
    plain rerun redoes it, where any other failed record is final (the test above)."""
    counted.update(status="failed", failure_kind=kind)
    runner.run_job(_cfg(), tmp_path / "job")
    assert runner.finished_record(tmp_path / "job")["failure_kind"] == kind
    assert runner.reusable_record(_cfg(), tmp_path / "job") is None
    counted["status"] = "ok"
    rec = runner.run_job(_cfg(), tmp_path / "job")
    assert counted["runs"] == 2 and rec["status"] == "ok" and not rec.get("_reused")


def test_a_record_of_another_task_version_is_not_reused(counted, tmp_path):
    """Same settings, but the record names another task id (written by an older task version
    or dataset): the job is redone, since the id is part of what the record measured."""
    from lfdbench.records import atomic_write_json, read_run_record

    cfg = _cfg()
    first = runner.run_job(cfg, tmp_path / "job")
    assert first["task"]["id"] == runner.JobSpec.from_config(cfg).task_id == "lasa/Angle-v2"
    rec = read_run_record(tmp_path / "job" / "run.json")
    rec["task"]["id"] = "lasa/Angle-v1"
    atomic_write_json(tmp_path / "job" / "run.json", rec)
    assert runner.reusable_record(cfg, tmp_path / "job") is None
    again = runner.run_job(cfg, tmp_path / "job")
    assert counted["runs"] == 2 and not again.get("_reused")
    assert again["task"]["id"] == "lasa/Angle-v2" and again["job_hash"] == first["job_hash"]


def test_reusable_record_answers_as_run_job_would_without_running(counted, tmp_path):
    """What the SLURM launcher asks before it submits a job: the record run_job would reuse."""
    job = tmp_path / "job"
    assert runner.reusable_record(_cfg(), job) is None  # nothing there yet
    first = runner.run_job(_cfg(), job)
    rec = runner.reusable_record(_cfg(), str(job))  # a path as text works too
    assert rec["_reused"] is True and rec["metrics"] == first["metrics"] == {"run": 1}
    assert runner.reusable_record(_cfg(force=True), job) is None
    assert runner.reusable_record(_cfg(retry_failed=True), job)["_reused"] is True  # it is ok
    other = _cfg()
    other["integrator"]["rtol"] = 1e-8
    assert runner.reusable_record(other, job) is None
    counted["status"] = "failed"
    runner.run_job(_cfg(force=True), job)
    assert runner.reusable_record(_cfg(), job)["status"] == "failed"  # a failure is final ...
    assert runner.reusable_record(_cfg(retry_failed=True), job) is None  # ... unless retried
    assert counted["runs"] == 2  # the answers ran nothing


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


# -- the execution settings' checks, unit by unit (issue #20's runner.py mutation run) ---------
# Each message starts with the key as the user typed it (``name``, ``timeout_s``, ``force``) and
# names the rule broken; the end-to-end forms are in test_bad_input.py and test_reliability.py.
@pytest.mark.parametrize("name", [None, "run", "a/b/c", "my run", "v1.2", "..hidden", "a-b_c"])
def test_check_output_name_accepts_relative_folder_names(name):
    runner.check_output_name(name)  # a space or a leading ".." inside a part is an ordinary name


@pytest.mark.parametrize("name,rule", [
    (5, "must be a non-empty folder name"),
    ("", "must be a non-empty folder name"),
    ("a\x00b", "must not contain control characters or backslashes"),
    ("a\x1fb", "must not contain control characters or backslashes"),
    ("a\x7fb", "must not contain control characters or backslashes"),  # DEL is one too
    ("a\\b", "must not contain control characters or backslashes"),
    ("/abs/path", "must be a folder name relative to output_root"),
    ("~/x", "must be a folder name relative to output_root"),
    ("~x", "must be a folder name relative to output_root"),
    ("a//b", "must stay inside output_root"),
    ("a/", "must stay inside output_root"),
    ("a/./b", "must stay inside output_root"),
    (".", "must stay inside output_root"),
    ("a/../b", "must stay inside output_root"),
    ("..", "must stay inside output_root"),
], ids=repr)
def test_check_output_name_names_the_rule_a_bad_name_breaks(name, rule):
    with pytest.raises(ConfigError) as err:
        runner.check_output_name(name)
    assert str(err.value).startswith(f"name {rule}") and str(err.value).endswith(f"got {name!r}")


@pytest.mark.parametrize("timeout", [0, 0.0, 0.5, 3600, runner.MAX_TIMEOUT_S])
def test_check_execution_keys_accepts_time_limits_from_0_to_30_days(timeout):
    assert runner.MAX_TIMEOUT_S == 30 * 24 * 3600
    runner.check_execution_keys({"timeout_s": timeout})


@pytest.mark.parametrize("timeout", [True, "5", -1, -1e-9, runner.MAX_TIMEOUT_S * (1 + 1e-9),
                                     1e300, float("inf"), float("nan")], ids=repr)
def test_check_execution_keys_rejects_other_time_limits(timeout):
    with pytest.raises(ConfigError) as err:
        runner.check_execution_keys({"timeout_s": timeout})
    message = str(err.value)
    assert message.startswith("timeout_s must be a number of seconds from 0") and \
        message.endswith(f"got {timeout!r}")


def test_check_execution_keys_checks_the_name():
    runner.check_execution_keys({"name": "sweeps/a"})
    with pytest.raises(ConfigError, match="^name must stay inside output_root"):
        runner.check_execution_keys({"name": "../escape"})


@pytest.mark.parametrize("key", ["force", "retry_failed", "figures", "save_rollouts"])
def test_check_execution_keys_wants_each_switch_true_or_false(key):
    for value in (True, False, None):
        runner.check_execution_keys({key: value})
    for value in ("yes", 1, 0):
        with pytest.raises(ConfigError) as err:
            runner.check_execution_keys({key: value})
        assert str(err.value) == f"{key} must be true or false, got {value!r}"
    runner.check_execution_keys({})  # nothing set: every setting at its default


def test_exit_code_for_gives_each_failure_kind_its_documented_code():
    """lfdbench/errors.py's codes: the ones EXIT_CODES names, FitFailed's for every
    ``fit_failed:<status>``, 0 for no failure and 1 for any other kind."""
    from lfdbench.errors import ContractError, FitFailed, InvalidDemonstrationError, OutputError

    assert runner.exit_code_for(None) == 0
    assert runner.exit_code_for("invalid_config") == ConfigError.exit_code == 2
    assert runner.exit_code_for("InvalidDemonstrationError") == \
        InvalidDemonstrationError.exit_code == 3
    assert runner.exit_code_for("ContractError") == ContractError.exit_code == 4
    assert runner.exit_code_for("OutputError") == OutputError.exit_code == 6
    for status in ("infeasible", "solver_inaccurate", ""):
        assert runner.exit_code_for(f"fit_failed:{status}") == FitFailed.exit_code == 5
    for kind in ("exception", "timeout", "cancelled", "diverged", "fit_failed", "FIT_FAILED:x"):
        assert runner.exit_code_for(kind) == 1, kind


# -- identity helpers --------------------------------------------------------------------------
def test_split_plugin_cfg_returns_the_name_and_a_copy_of_the_rest():
    node = {"name": "vfp", "degree": 3}
    assert runner.split_plugin_cfg(node, "method") == ("vfp", {"degree": 3})
    assert node == {"name": "vfp", "degree": 3}  # the caller's config is left alone


@pytest.mark.parametrize("node,message", [
    (None, "method config has no 'name' (choose one with method=NAME)"),
    ({}, "method config has no 'name' (choose one with method=NAME)"),
    ({"degree": 3}, "method config has no 'name' (choose one with method=NAME)"),
    ({"name": 3}, "method.name must be a string, got 3"),
    ({"name": None}, "method.name must be a string, got None"),
])
def test_split_plugin_cfg_names_a_missing_or_wrong_name(node, message):
    with pytest.raises(ConfigError) as err:
        runner.split_plugin_cfg(node, "method")
    assert str(err.value) == message


def test_a_partial_plugin_config_gets_the_identity_of_the_full_one():
    """_with_defaults: a method or task given by name only (the Python API) is filled in with
    the constructor defaults, which the generated configs hold, so both share a folder."""
    cfg = composed("vfp", "lasa")
    partial = {**cfg, "method": {"name": "vfp"}, "task": {"name": "lasa"}}
    assert runner.JobSpec.from_config(partial).cfg["method"] == cfg["method"]
    assert runner.job_id(partial) == runner.job_id(cfg)
    assert runner.job_hash(partial) == runner.job_hash(cfg)


def test_a_job_id_is_one_safe_folder_name_even_for_odd_or_missing_names():
    """<method>__<task id>__<hash>: characters other than letters, digits, '-', '_', '.'
    become '_'; a missing name reads 'unknown'; an invalid task (no task id) gives its name."""
    cfg = composed("vfp", "lasa")
    digest = runner.job_hash(cfg)
    assert runner.job_id(cfg) == f"vfp__lasa_Angle-v2__{digest}"
    odd = {**cfg, "method": {"name": "my method/../x"}}  # an unknown plugin: taken as given
    spec = runner.JobSpec.from_config(odd)
    assert spec.id == f"my_method_.._x__lasa_Angle-v2__{spec.hash}" and "/" not in spec.id
    no_names = {**cfg, "method": {"degree": 2}, "task": {"shape": "Angle"}}
    spec = runner.JobSpec.from_config(no_names)
    assert spec.task_id is None and spec.id == f"unknown__unknown__{spec.hash}"
    bad_task = copy.deepcopy(cfg)
    bad_task["task"]["shape"] = "NoSuchShape"
    spec = runner.JobSpec.from_config(bad_task)
    assert spec.task_id is None and spec.id == f"vfp__lasa__{spec.hash}"
    assert spec.hash != digest


def test_same_value_needs_the_same_type_as_well_as_equality():
    """An added parameter is left out of the identity only at its declared default itself:
    ``True`` or ``1`` for a default ``1.0`` is another setting (True == 1 == 1.0 in Python)."""
    assert runner._same_value(0.01, 0.01) and runner._same_value(None, None)
    assert not runner._same_value(1, 1.0) and not runner._same_value(True, 1)
    assert not runner._same_value(0.0, None) and not runner._same_value(0.01, 0.1)
