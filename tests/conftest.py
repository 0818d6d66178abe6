"""Shared fixtures.

The third-party test plugins, a method package in ``tests/plugin_pkg`` and a
task package in ``tests/task_pkg``, are installed with ``pip install --target``
into session folders and made visible only to the tests that ask for them
(``toy_plugin``, ``toy_task``), so they never leak into the user's environment
or into the real result tables.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PLUGIN_SRC = REPO / "tests" / "plugin_pkg"
TASK_PLUGIN_SRC = REPO / "tests" / "task_pkg"


class _MutantPluginAlias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Under mutmut, ``lfdbench.tasks.X`` / ``lfdbench.methods.X`` are the mutated copies.

    The editable install maps ``lfdbench.tasks`` and ``lfdbench.methods`` to the repo's
    ``tasks/`` and ``methods/``, so without this the tests would exercise the unmutated
    plugins and every plugin mutant would survive. mutmut names a mutant by its file's path
    (``tasks.lasa.task.x_f__mutmut_1``) and its trampoline compares that with the function's
    ``__module__``, so the copy in ``mutants/`` is imported under its top-level name
    (``tasks.lasa.task``) and the ``lfdbench.`` name made an alias of that same module object.
    Test-only: nothing outside the tests' process sees it (subprocesses use the install).
    """

    ALIASES = {"lfdbench.tasks": "tasks", "lfdbench.methods": "methods"}

    def find_spec(self, fullname, path=None, target=None):
        for alias, real in self.ALIASES.items():
            if fullname == alias or fullname.startswith(alias + "."):
                module = importlib.import_module(real + fullname[len(alias):])
                return importlib.util.spec_from_loader(fullname, self, is_package=hasattr(
                    module, "__path__"))
        return None

    def create_module(self, spec):
        short = next(real + spec.name[len(alias):] for alias, real in self.ALIASES.items()
                     if spec.name == alias or spec.name.startswith(alias + "."))
        module = sys.modules[short]
        self._own_spec = module.__spec__
        return module

    def exec_module(self, module):
        module.__spec__ = self._own_spec  # the import system overwrote it with the alias's


def _alias_plugins_to_mutants():
    """Install :class:`_MutantPluginAlias` when mutmut runs these tests on its copy."""
    if "MUTANT_UNDER_TEST" not in os.environ:  # set by mutmut in every phase of a run
        return
    if REPO.name != "mutants" or not (REPO / "tasks").is_dir():
        return  # the tests are not mutmut's copy next to its copied plugins
    if any(isinstance(f, _MutantPluginAlias) or type(f).__name__ == "_MutantPluginAlias"
           for f in sys.meta_path):
        return
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    sys.meta_path.insert(0, _MutantPluginAlias())


_alias_plugins_to_mutants()


def _clear_plugin_caches():
    from lfdbench import registry

    registry.clear_caches()


def _install(src: Path, target: Path) -> Path:
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--target", str(target), str(src)],
                   check=True, capture_output=True, text=True)
    return target


@pytest.fixture(scope="session")
def toy_plugin_dir(tmp_path_factory) -> Path:
    """Folder holding the installed toy method plugin (on no path by default)."""
    return _install(PLUGIN_SRC, tmp_path_factory.mktemp("toy_plugin_site"))


@pytest.fixture(scope="session")
def toy_task_dir(tmp_path_factory) -> Path:
    """Folder holding the installed toy task plugin (on no path by default)."""
    return _install(TASK_PLUGIN_SRC, tmp_path_factory.mktemp("toy_task_site"))


def _on_path(folder: Path, monkeypatch, module_prefix: str):
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        filter(None, [str(folder), os.environ.get("PYTHONPATH", "")])))
    _clear_plugin_caches()
    yield folder
    for name in [m for m in sys.modules if m.startswith(module_prefix)]:
        del sys.modules[name]
    monkeypatch.undo()
    _clear_plugin_caches()


@pytest.fixture
def toy_plugin(toy_plugin_dir, monkeypatch):
    """Put the toy method plugin on sys.path (and PYTHONPATH for subprocesses)."""
    yield from _on_path(toy_plugin_dir, monkeypatch, "lfdbench_toyplugin")


@pytest.fixture
def toy_task(toy_task_dir, monkeypatch):
    """Put the toy task plugin on sys.path (and PYTHONPATH for subprocesses)."""
    yield from _on_path(toy_task_dir, monkeypatch, "lfdbench_toytask")


def run_cli(args: list[str], cwd: Path, timeout: float = 300, env: dict | None = None):
    """Run ``lfdbench ARGS`` in a subprocess; return the CompletedProcess."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-m", "lfdbench.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env=full_env)


#: task overrides that make a LASA evaluation quick (short long-rollout horizon)
FAST_TASK = ["task.horizon_factor=3", "figures=false"]
