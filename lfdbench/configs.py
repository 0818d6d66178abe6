"""Hydra configs generated from the plugins' constructors.

A plugin's constructor signature is the one place its defaults are written
(as for scikit-learn estimators). At start-up every registered method and task
(built-in and entry-point, broken ones left out) gets a config node
``method/<name>`` or ``task/<name>`` in Hydra's ConfigStore holding ``name``
and every parameter with its default, so ``method=cvfp method.degree=3`` and
``method=glob(*)`` work for third-party plugins exactly as for the built-ins.
Experiment overlays (``conf/experiment/*.yaml``) hold only deliberate overrides.
"""

from __future__ import annotations

import math

from . import registry
from .errors import ContractError

GROUP_KINDS = ("method", "task")


def yaml_value(value, where: str):
    """A default as a plain YAML value (tuples become lists); ContractError if it has none."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ContractError(f"{where}: default {value!r} cannot be written in a config")
        return value
    if isinstance(value, (list, tuple)):
        return [yaml_value(v, where) for v in value]
    if isinstance(value, dict):
        return {str(k): yaml_value(v, where) for k, v in value.items()}
    raise ContractError(f"{where}: default {value!r} of type {type(value).__name__} cannot be "
                        "written in a config; use None, a number, a string, a list or a dict")


def config_node(kind: str, cls) -> dict:
    """``{"name": ..., <param>: <default>, ...}`` for a plugin class."""
    where = f"{kind} {cls.name!r}"
    defaults = cls.default_params()
    missing = [k for k, v in defaults.items() if v is _EMPTY]
    if missing:
        raise ContractError(f"{where}: parameter(s) {missing} have no default; every "
                            "constructor parameter needs one")
    return {"name": cls.name, **{k: yaml_value(v, where) for k, v in defaults.items()}}


def _empty():
    import inspect

    return inspect.Parameter.empty


_EMPTY = _empty()


def register_plugin_configs() -> dict[str, list[str]]:
    """Store a config node per loadable plugin; return the names stored per group.

    A plugin whose defaults cannot be written as a config is left out (``lfdbench
    check-method`` says why).
    """
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    stored: dict[str, list[str]] = {}
    for kind in GROUP_KINDS:
        stored[kind] = []
        for name, cls in registry.loadable(kind).items():
            try:
                node = config_node(kind, cls)
            except ContractError:
                continue
            store.store(group=kind, name=name, node=node, provider="lfdbench")
            stored[kind].append(name)
    return stored
