"""Check every job of a run or sweep before any of them starts.

A typo in a sweep value (``task.shape=Anlge``, ``method.degree=abc``) or an
unknown key in an experiment overlay (``sed: 7``, ``metod: cvfp``) is a
mistake in the command, not a result: :func:`check_jobs` finds all of them
first, one line each with a "did you mean", and the command exits 2 before
any folder is made. The checks are the ones a job makes itself
(:func:`lfdbench.registry.make` applies each plugin's constraint table,
:func:`lfdbench.runner.check_execution_keys` the execution settings).
"""

from __future__ import annotations

from functools import lru_cache

from .errors import ConfigError, LfdBenchError


class InvalidJobsError(ConfigError):
    """One or more jobs of a command are misconfigured; ``problems`` holds one line each."""

    def __init__(self, problems: list[str], n_jobs: int):
        self.problems = list(dict.fromkeys(problems))
        self.n_jobs = n_jobs
        what = "the run" if n_jobs == 1 else f"{n_jobs} jobs"
        head = f"{len(self.problems)} problem(s) in the configuration of {what}; nothing was run"
        super().__init__("\n".join([head] + self.problems))


class Abort(BaseException):
    """Carries an error out of a Hydra callback (Hydra turns an Exception there into a warning)."""

    def __init__(self, error: Exception):
        super().__init__(str(error))
        self.error = error


@lru_cache(maxsize=None)
def known_keys() -> tuple[str, ...]:
    """Top-level config keys: those of ``conf/config.yaml`` plus the plugin groups."""
    from importlib import resources

    import yaml

    text = resources.files("lfdbench.conf").joinpath("config.yaml").read_text()
    keys = [k for k in (yaml.safe_load(text) or {}) if k != "defaults"]
    return tuple(dict.fromkeys(keys + ["method", "task", "hydra"]))


def job_problems(job_cfg: dict) -> list[str]:
    """What is wrong with one job's resolved config (empty if nothing)."""
    from . import registry
    from .integrate import IntegratorSettings
    from .runner import _fill_seed, check_execution_keys, split_plugin_cfg

    problems = []
    for key in job_cfg:
        if key not in known_keys():
            problems.append(f"unknown config key {key!r}"
                            f"{registry.did_you_mean(key, known_keys())} "
                            f"(known: {', '.join(k for k in known_keys() if k != 'hydra')})")
    try:
        check_execution_keys(job_cfg)
    except LfdBenchError as exc:
        problems.append(str(exc))
    for key in ("name", "output_root"):
        if key in job_cfg and not isinstance(job_cfg[key], str):
            problems.append(f"{key} must be a string, got {job_cfg[key]!r}")
    seed = job_cfg.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        problems.append(f"seed must be an integer, got {seed!r}")
        seed = 0
    integrator = job_cfg.get("integrator") or {}
    if not isinstance(integrator, dict):
        problems.append(f"integrator must be a mapping, got {integrator!r}")
    else:
        import inspect

        valid = [p for p in inspect.signature(IntegratorSettings).parameters]
        unknown = [k for k in integrator if k not in valid]
        for k in unknown:
            problems.append(f"integrator has no setting {k!r}{registry.did_you_mean(k, valid)} "
                            f"(settings: {', '.join(valid)})")
        if not unknown:
            try:
                IntegratorSettings(**integrator)
            except (LfdBenchError, TypeError, ValueError) as exc:
                problems.append(str(exc))
    for kind in ("method", "task"):
        try:
            name, params = split_plugin_cfg(job_cfg.get(kind), kind)
            if kind == "method":
                params = _fill_seed(registry.get_class("method", name), params, seed)
            registry.make(kind, name, params)
        except LfdBenchError as exc:
            problems.append(str(exc))
        except Exception as exc:  # a plugin's constructor or checks raising something else
            problems.append(f"{kind}: {type(exc).__name__}: {exc}")
    return problems


def check_jobs(job_cfgs: list[dict]) -> None:
    """Raise :class:`InvalidJobsError` listing every problem of every job (each line once)."""
    problems = []
    for cfg in job_cfgs:
        problems += job_problems(cfg)
    if problems:
        raise InvalidJobsError(problems, len(job_cfgs))


def _group_problem(override: str) -> str | None:
    """``method=cvfpp`` -> "unknown method 'cvfpp'; did you mean 'cvfp'?" (None if fine)."""
    from . import registry

    key, _, value = override.partition("=")
    key = key.lstrip("+~")
    if key not in ("method", "task"):
        return None
    names = registry.available(key)
    if value in names:
        return None
    return (f"unknown {key} {value!r}{registry.did_you_mean(value, names)} "
            f"(registered: {', '.join(names) or 'none'})")


def sweep_job_overrides(config) -> list[list[str]]:
    """Every job's overrides, expanded as Hydra's basic sweeper does it."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    loader = GlobalHydra.instance().config_loader()
    params = config.hydra.sweeper.get("params") or {}
    overrides = [f"{k}={v}" for k, v in params.items()] + list(config.hydra.overrides.task)
    parsed = OverridesParser.create(config_loader=loader).parse_overrides(overrides)
    return BasicSweeper.split_arguments(parsed, None)[0]


def sweep_job_configs(config, exact: bool = False,
                      batches: list[list[str]] | None = None) -> tuple[list[dict], list[str], int]:
    """Each job's resolved config (without ``hydra``), the problems found composing them,
    and the number of jobs.

    Hydra composes each job from scratch (~70 ms); here the jobs that choose the same
    config groups share one composition, and each job's value overrides are applied to a
    copy with Hydra's own function (``exact``: compose every job as Hydra does). A job
    whose overrides fail that way is composed again exactly, for Hydra's own message.
    ``batches``: the jobs' overrides if already expanded (:func:`sweep_job_overrides`).
    """
    import copy

    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from .app import _job_cfg_from_root

    loader = GlobalHydra.instance().config_loader()
    parser = OverridesParser.create(config_loader=loader)
    jobs, problems = [], []
    batches = sweep_job_overrides(config) if batches is None else batches
    groups_of: dict[str, bool] = {}
    composed: dict[tuple, object] = {}

    def is_group(override) -> bool:
        key = override.key_or_group
        if key not in groups_of:
            try:
                groups_of[key] = bool(loader.get_group_options(key))
            except Exception:
                groups_of[key] = False
        return groups_of[key]

    for overrides in batches:
        bad = [p for p in map(_group_problem, overrides) if p]
        if bad:
            problems += bad
            continue
        try:
            if exact:
                raise LookupError
            parsed = parser.parse_overrides(list(overrides))
            groups = tuple(o.input_line for o in parsed if is_group(o))
            values = [o for o in parsed if not is_group(o)]
            if groups not in composed:
                composed[groups] = loader.load_sweep_config(config, list(groups))
            cfg = copy.deepcopy(composed[groups])
            ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
            jobs.append(_job_cfg_from_root(cfg))
            continue
        except Exception:
            pass
        try:
            cfg = loader.load_sweep_config(config, list(overrides))
            jobs.append(_job_cfg_from_root(cfg))
        except Exception as exc:  # Hydra's own composition message (e.g. an unknown key)
            problems.append(_composition_problem(exc, overrides, config))
    return jobs, problems, len(batches)


def _default_choice(kind: str) -> str | None:
    from importlib import resources

    import yaml

    text = resources.files("lfdbench.conf").joinpath("config.yaml").read_text()
    for entry in (yaml.safe_load(text) or {}).get("defaults", []):
        if isinstance(entry, dict) and kind in entry:
            return entry[kind]
    return None


def _composition_problem(exc: Exception, overrides, config) -> str:
    """Hydra's composition error as one line; a misspelled key with a hint."""
    import inspect
    import re
    import sys

    from . import registry
    from .integrate import IntegratorSettings

    text = str(exc)
    m = re.search(r"Could not override '([^']+)'", text)
    if not m:
        return " ".join(text.split())
    key = m.group(1)
    head, _, rest = key.partition(".")
    if head in ("method", "task") and rest:
        words = list(overrides) + sys.argv[1:]
        chosen = [o.split("=", 1)[1] for o in words if o.lstrip("+~").split("=")[0] == head]
        name = (chosen[-1].split(",")[0] if chosen else None) or \
            (config.get(head) or {}).get("name") or _default_choice(head)
        try:
            valid = registry.get_class(head, name)._param_names()
            return (f"{head} {name!r} has no parameter {rest!r}"
                    f"{registry.did_you_mean(rest, valid)}; it takes {sorted(valid)}")
        except (LfdBenchError, TypeError):
            pass
    if head == "integrator" and rest:
        valid = list(inspect.signature(IntegratorSettings).parameters)
        return (f"integrator has no setting {rest!r}{registry.did_you_mean(rest, valid)} "
                f"(settings: {', '.join(valid)})")
    return (f"unknown config key {key!r}{registry.did_you_mean(key, known_keys())} "
            f"(to add a new key on purpose: +{key}=...)")


def check_sweep(config) -> int:
    """Check every job of the sweep ``config`` describes; return their number.

    Raises :class:`InvalidJobsError` before anything is written.
    """
    _CHECKED_JOBS.clear()
    batches = sweep_job_overrides(config)
    jobs, problems, n_jobs = sweep_job_configs(config, batches=batches)
    for cfg in jobs:
        problems += job_problems(cfg)
    if problems:
        raise InvalidJobsError(problems, n_jobs)
    _CHECKED_JOBS.update(tuple(job) for job in batches)
    return n_jobs


#: the overrides of every job the last :func:`check_sweep` passed
_CHECKED_JOBS: set = set()


def sweep_jobs_checked(batch) -> bool:
    """Whether :func:`check_sweep` has passed every job of ``batch`` (lists of overrides),
    so that the sweeper need not compose them again to check them
    (``hydra_plugins.lfdbench_launcher.sweeper``)."""
    return bool(batch) and all(tuple(job) in _CHECKED_JOBS for job in batch)
