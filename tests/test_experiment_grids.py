"""The LASA experiment grids (issue #16): lasa_all is the paper's five methods whatever is
installed; lasa_modern's two grids cover nine methods x 30 shapes, seeds 0,1,2 for the seeded
methods only, with no job twice; a method that is not installed fails the pre-sweep check."""

from __future__ import annotations

import inspect
from collections import Counter

import pytest

from lfdbench import registry

SHAPES = 30
PAPER_METHODS = {"vfp", "cvfp", "dmp", "seds", "clfdm"}
SEEDED = {"seds", "clfdm", "lpvds", "nnbc", "sdsef", "sdd"}
UNSEEDED = {"vfp", "cvfp", "dmp"}


def _compose(experiment):
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from lfdbench import app  # noqa: F401  (plugin configs, resolvers)
    from lfdbench.validate import sweep_job_configs, sweep_job_overrides

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module("lfdbench.conf", version_base="1.3"):
            cfg = compose("config", overrides=[f"+experiment={experiment}"],
                          return_hydra_config=True)
            overrides = sweep_job_overrides(cfg)
            jobs, problems, n = sweep_job_configs(cfg)
    finally:
        GlobalHydra.instance().clear()
    grid = []
    for job in overrides:
        kv = dict(o.split("=", 1) for o in job)
        grid.append((kv["method"], int(kv.get("seed", 0)), kv["task.shape"]))
    return grid, jobs, problems, n, cfg


def test_lasa_all_is_the_five_paper_methods():
    grid, jobs, problems, n, _ = _compose("lasa_all")
    assert problems == [] and n == len(jobs) == 5 * SHAPES
    assert {j["method"]["name"] for j in jobs} == PAPER_METHODS
    assert {j["seed"] for j in jobs} == {0}


def test_lasa_modern_grids_cover_nine_methods_without_duplicates():
    seeded, _, _, n_seeded, cfg_a = _compose("lasa_modern")
    unseeded, _, _, n_unseeded, cfg_b = _compose("lasa_modern_unseeded")
    assert cfg_a.name == cfg_b.name == "lasa_modern" and cfg_a.output_root == "results"
    assert n_seeded == len(SEEDED) * 3 * SHAPES and n_unseeded == len(UNSEEDED) * SHAPES
    everything = seeded + unseeded
    assert len(set(everything)) == len(everything)  # no job twice
    assert {m for m, _, _ in everything} == SEEDED | UNSEEDED
    seeds = {m: {s for mm, s, _ in everything if mm == m} for m in SEEDED | UNSEEDED}
    assert all(seeds[m] == {0, 1, 2} for m in SEEDED)
    assert all(seeds[m] == {0} for m in UNSEEDED)
    assert Counter(sh for _, _, sh in everything).most_common()[-1][1] == \
        len(SEEDED) * 3 + len(UNSEEDED)  # every shape has every (method, seed)


@pytest.mark.parametrize("name", sorted(PAPER_METHODS | {"lpvds"}))
def test_a_method_is_swept_over_seeds_exactly_when_its_fit_takes_one(name):
    """The seeded set is the installed methods with a seed (or random_state) parameter."""
    params = inspect.signature(registry.get_class("method", name)).parameters
    takes_seed = bool({"seed", "random_state"} & set(params))
    assert takes_seed == (name in SEEDED)


def test_a_method_that_is_not_installed_fails_the_pre_sweep_check():
    _, jobs, problems, n, _ = _compose("lasa_modern")
    missing = sorted({"nnbc", "sdsef", "sdd"} - set(registry.available("method")))
    if not missing:
        pytest.skip("the neural plugins are installed")
    for name in missing:
        assert any(f"unknown method {name!r}" in p for p in problems), problems
    assert n == len(SEEDED) * 3 * SHAPES
