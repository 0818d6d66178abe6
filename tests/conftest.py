"""Shared fixtures.

The third-party test plugins, a method package in ``tests/plugin_pkg`` and a
task package in ``tests/task_pkg``, are installed with ``pip install --target``
into session folders and made visible only to the tests that ask for them
(``toy_plugin``, ``toy_task``), so they never leak into the user's environment
or into the real result tables.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PLUGIN_SRC = REPO / "tests" / "plugin_pkg"
TASK_PLUGIN_SRC = REPO / "tests" / "task_pkg"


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
