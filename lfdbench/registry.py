"""Plugin discovery.

Built-in plugins live in ``lfdbench.methods`` (repo folder ``methods/``) and
``lfdbench.tasks`` (``tasks/``): each module or package there whose name does
not start with ``_`` is a plugin provider. Every public, concrete
:class:`~lfdbench.Method` (or :class:`~lfdbench.Task`) subclass it defines with
its own ``name`` registers under that name; a one-class module may leave
``name`` out and is registered under the module's name. A package may so hold
a family (``methods/polyfield/`` registers ``vfp`` and ``cvfp``).

Third-party packages register theirs under the entry-point groups
``lfdbench.methods`` and ``lfdbench.tasks`` (``name = "pkg.mod:Class"``) and
are imported only when asked for. A provider that fails to import is listed
with its reason (``lfdbench list``), never fatal to the others. When the
module it misses is a requirement of one of its distribution's optional extras
(``Requires-Dist: name; extra == "x"``), it is listed as unavailable with the
command that installs that extra (:func:`missing_extra_hint`).

A plugin's ``preload`` modules (heavy libraries it imports only when it runs)
are looked up, not imported, at discovery (a missing one makes the plugin
unavailable, as a failed import does) and imported by :func:`get_class`, which
resolves a plugin for a job.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import inspect
import pkgutil
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata

from .errors import ContractError, UnknownPluginError
from .method import Method
from .task import Task

GROUPS = {"method": ("lfdbench.methods", Method), "task": ("lfdbench.tasks", Task)}


@dataclass(frozen=True)
class PluginInfo:
    """Where a plugin comes from, and its class once imported (or why it cannot be)."""

    kind: str  # "method" or "task"
    name: str
    target: str  # "module" or "module:Class"
    source: str  # "built-in" or "entry point (dist x.y)"
    cls: type | None = None
    error: str | None = None  # why the provider could not be imported
    dist: str | None = None  # the distribution that provides it (for an install hint)

    def load(self) -> type:
        """The plugin's class (imports an entry point on first use)."""
        if self.error is not None:
            raise _cannot_import(self.kind, self.name, self.target, self.error)
        if self.cls is not None:
            return self.cls
        return _load_entry_point(self.kind, self.name, self.target, self.dist)


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def missing_extra_hint(exc: BaseException, dist: str | None) -> str | None:
    """``"unavailable: needs ... (pip install 'dist[extra]')"`` if ``exc`` is a missing module
    that distribution ``dist`` lists under an optional extra, else None.

    The missing module's top-level name is matched against the names of the
    extra's requirements (``-``, ``_`` and ``.`` alike, case-insensitive): a
    missing module is not installed, so no installed metadata maps it.
    """
    if not isinstance(exc, ModuleNotFoundError) or not exc.name or not dist:
        return None
    top = exc.name.split(".")[0]
    try:
        requires = metadata.requires(dist) or []
    except metadata.PackageNotFoundError:
        return None
    wanted = {_normalise(top)}
    for requirement in requires:
        match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*).*;.*\bextra\s*==\s*['\"]([^'\"]+)['\"]",
                         requirement)
        if match and _normalise(match.group(1)) in wanted:
            extra = match.group(2)
            return (f"unavailable: needs the optional extra {extra!r} (No module named "
                    f"{top!r}); install it with: pip install '{dist}[{extra}]'")
    return None


def _import_failure(exc: BaseException, dist: str | None) -> str:
    """The one-line reason a provider did not import."""
    return missing_extra_hint(exc, dist) or f"{type(exc).__name__}: {exc}"


@lru_cache(maxsize=None)
def _load_entry_point(kind: str, name: str, target: str, dist: str | None = None) -> type:
    base = GROUPS[kind][1]
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # an ImportError, or anything a broken module raises
        raise _cannot_import(kind, name, target, _import_failure(exc, dist)) from exc
    cls = getattr(module, attr, None) if attr else None
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ContractError(f"{target} is not a lfdbench {base.__name__} subclass")
    if not getattr(cls, "name", ""):
        cls.name = name
    missing = _missing_preload(cls)
    if missing is not None:
        raise _cannot_import(kind, name, target, _import_failure(missing, dist))
    return cls


def _cannot_import(kind: str, name: str, target: str, reason: str) -> ContractError:
    """The one error for a plugin that cannot be used: its provider or a preload failed."""
    return ContractError(f"{kind} plugin {name!r} ({target}) cannot be imported: {reason}")


def _missing_preload(cls) -> ModuleNotFoundError | None:
    """The error importing ``cls.preload`` would raise for a package that is not installed
    (looked up, not imported: discovery stays cheap), or None."""
    for module_name in getattr(cls, "preload", ()):
        top = str(module_name).partition(".")[0]
        try:
            found = importlib.util.find_spec(top) is not None
        except ImportError:  # a finder that refuses the name: as good as absent
            found = False
        if not found:
            return ModuleNotFoundError(f"No module named {top!r}", name=top)
    return None


def _provided_classes(module, base) -> list[type]:
    """The plugin classes a built-in provider module or package defines."""
    own = [obj for obj in vars(module).values()
           if isinstance(obj, type) and issubclass(obj, base) and obj is not base
           and obj.__module__.startswith(module.__name__) and not obj.__name__.startswith("_")
           and not inspect.isabstract(obj)]
    named = [c for c in own if "name" in vars(c) and vars(c)["name"]]
    if named:
        return named
    if len(own) == 1:
        own[0].name = module.__name__.rsplit(".", 1)[-1]
        return own
    raise ContractError(f"built-in provider {module.__name__} must define one {base.__name__} "
                        f"subclass, or give each its own `name`; found {[c.__name__ for c in own]}")


def _own_distribution() -> str:
    """The distribution that ships the built-in plugins (this package's)."""
    return __name__.split(".")[0]


@lru_cache(maxsize=None)
def _plugins(kind: str) -> dict[str, PluginInfo]:
    group, base = GROUPS[kind]
    package = importlib.import_module(group)
    found: dict[str, PluginInfo] = {}
    for mod in pkgutil.iter_modules(package.__path__):
        if mod.name.startswith("_"):
            continue
        module_name = f"{group}.{mod.name}"
        try:
            classes = _provided_classes(importlib.import_module(module_name), base)
        except Exception as exc:
            found[mod.name] = PluginInfo(kind, mod.name, module_name, "built-in",
                                         error=_import_failure(exc, _own_distribution()),
                                         dist=_own_distribution())
            continue
        missing = next((m for m in map(_missing_preload, classes) if m is not None), None)
        if missing is not None:
            found[mod.name] = PluginInfo(kind, mod.name, module_name, "built-in",
                                         error=_import_failure(missing, _own_distribution()),
                                         dist=_own_distribution())
            continue
        for cls in classes:
            if cls.name in found:
                raise ContractError(f"{kind} {cls.name!r} is defined by {module_name} and "
                                    f"{found[cls.name].target}")
            found[cls.name] = PluginInfo(kind, cls.name, f"{module_name}:{cls.__name__}",
                                         "built-in", cls=cls)
    for ep in metadata.entry_points(group=group):
        dist = ep.dist.name + " " + ep.dist.version if ep.dist else "unknown distribution"
        if ep.name in found:
            raise ContractError(f"{kind} {ep.name!r} from {dist} clashes with {found[ep.name].source}")
        found[ep.name] = PluginInfo(kind, ep.name, ep.value, f"entry point ({dist})",
                                    dist=ep.dist.name if ep.dist else None)
    return dict(sorted(found.items()))


def clear_caches():
    """Forget discovered plugins (after installing or removing one in this process)."""
    _plugins.cache_clear()
    _load_entry_point.cache_clear()
    importlib.invalidate_caches()


def available(kind: str) -> dict[str, PluginInfo]:
    """All registered plugins of ``kind`` ("method" or "task"), by name, broken ones included."""
    return _plugins(kind)


def loadable(kind: str) -> dict[str, type]:
    """The classes of every plugin of ``kind`` that imports, by name."""
    out = {}
    for name, info in _plugins(kind).items():
        try:
            out[name] = info.load()
        except ContractError:
            continue
    return out


def did_you_mean(word: str, choices) -> str:
    """``"; did you mean 'Angle'?"`` or ``""``."""
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def plugin_info(kind: str, name: str) -> PluginInfo:
    plugins = _plugins(kind)
    if name not in plugins:
        raise UnknownPluginError(f"unknown {kind} {name!r}{did_you_mean(name, plugins)} "
                                 f"(registered: {', '.join(plugins) or 'none'})")
    return plugins[name]


def get_class(kind: str, name: str):
    """The class of plugin ``name``, with its ``preload`` modules imported (they are what a
    job of it needs: imported here, in a sweep worker, they are inherited by its forked jobs).

    Raises
    ------
    UnknownPluginError
        No plugin of that name.
    ContractError
        The plugin, or one of its ``preload`` modules, cannot be imported.
    """
    info = plugin_info(kind, name)
    cls = info.load()
    for module_name in cls.preload:
        try:
            importlib.import_module(module_name)
        except Exception as exc:
            reason = _import_failure(exc, info.dist or _own_distribution())
            raise _cannot_import(kind, name, info.target, reason) from exc
    return cls


def make(kind: str, name: str, params: dict | None = None):
    """Instantiate plugin ``name`` with keyword parameters from a config, checked.

    Raises
    ------
    UnknownPluginError
        For an unknown plugin or parameter name.
    ConfigError
        For a value that breaks the plugin's ``param_constraints``.
    """
    cls = get_class(kind, name)
    params = dict(params or {})
    valid = cls._param_names()
    unknown = sorted(set(params) - set(valid))
    if unknown:
        hint = did_you_mean(unknown[0], valid)
        raise UnknownPluginError(f"{kind} {name!r} has no parameter(s) {unknown}{hint}; "
                                 f"it takes {sorted(valid)}")
    try:
        obj = cls(**params)
    except TypeError as exc:
        raise UnknownPluginError(f"{kind} {name!r}: {exc}") from None
    return obj.validate_params()


def config_packages() -> list[str]:
    """Packages holding Hydra configs, built-in first (``lfdbench.configs`` group)."""
    pkgs = ["lfdbench.conf"]
    for ep in metadata.entry_points(group="lfdbench.configs"):
        if ep.value not in pkgs:
            pkgs.append(ep.value)
    return pkgs
