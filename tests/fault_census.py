"""Fault census: how many faults the fault-tolerance tests inject and survive.

The tests in ``test_faults.py``, ``test_bad_input.py``, ``test_determinism.py`` and
``test_reliability.py`` (issue #13: a real full tmpfs, two runs into one folder, malformed
records and artefacts, job isolation, output names and roots) report what they do through
:data:`census`:

- ``with census.fault("label"):`` counts one injected fault, and one survived
  fault if the block (which holds the test's assertions about it) passes;
- ``census.bad_input("label")`` counts one bad input tried (every hypothesis
  example counts);
- ``census.records(expected=..., found=...)`` counts records lost: finished
  jobs whose complete ``run.json`` is missing or changed after a fault.

The first test to use the census registers a small pytest plugin that prints
the totals at the end of the run and writes them to
``.pytest_cache/fault_census.json``. ``python tests/fault_census.py`` runs the
four test files and prints the figures (``--last`` prints the last run's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
CENSUS_FILE = REPO / ".pytest_cache" / "fault_census.json"
TEST_FILES = ("test_faults.py", "test_bad_input.py", "test_determinism.py",
              "test_reliability.py")


class Census:
    """Counters of faults injected and survived, bad inputs tried, records lost."""

    def __init__(self):
        self.injected: Counter = Counter()
        self.survived: Counter = Counter()
        self.inputs: Counter = Counter()
        self.records_expected = 0
        self.records_lost = 0

    @contextmanager
    def fault(self, label: str):
        self.injected[label] += 1
        yield
        self.survived[label] += 1  # reached only if the test's checks in the block passed

    def bad_input(self, label: str, n: int = 1):
        self.inputs[label] += n

    def records(self, *, expected: int, found: int):
        self.records_expected += expected
        self.records_lost += max(expected - found, 0)

    def totals(self) -> dict:
        return {"faults_injected": sum(self.injected.values()),
                "faults_survived": sum(self.survived.values()),
                "fault_kinds": len(self.injected),
                "bad_inputs_tried": sum(self.inputs.values()),
                "bad_input_kinds": len(self.inputs),
                "records_checked": self.records_expected,
                "records_lost": self.records_lost}

    def lines(self) -> list[str]:
        t = self.totals()
        return [f"faults injected: {t['faults_injected']} ({t['fault_kinds']} kinds), "
                f"survived: {t['faults_survived']}",
                f"bad inputs tried: {t['bad_inputs_tried']} ({t['bad_input_kinds']} kinds)",
                f"records lost: {t['records_lost']} of {t['records_checked']} checked"]


census = Census()


class _CensusPlugin:
    def pytest_terminal_summary(self, terminalreporter):
        terminalreporter.write_sep("-", "lfdbench fault census")
        for line in census.lines():
            terminalreporter.write_line(line)
        try:
            CENSUS_FILE.parent.mkdir(parents=True, exist_ok=True)
            CENSUS_FILE.write_text(json.dumps({**census.totals(),
                                               "faults": dict(census.injected),
                                               "survived": dict(census.survived),
                                               "bad_inputs": dict(census.inputs)}, indent=2))
        except OSError:
            pass


@pytest.fixture(autouse=True)
def _census_plugin(request):
    """Autouse in the modules that import it: print the census at the end of the run."""
    pm = request.config.pluginmanager
    if not pm.has_plugin("lfdbench_fault_census"):
        pm.register(_CensusPlugin(), "lfdbench_fault_census")
    yield


# -- helpers shared by the fault tests ---------------------------------------------------------
def run_cli_many(arg_lists: list[list[str]], cwd: Path, parallel: int = 3, timeout: float = 300,
                 env: dict | None = None) -> list[subprocess.CompletedProcess]:
    """Run several ``lfdbench`` commands, a few at a time; results in the given order."""
    full_env = {**os.environ, **(env or {})}
    results: list[subprocess.CompletedProcess | None] = [None] * len(arg_lists)
    pending = list(enumerate(arg_lists))
    running: list[tuple[int, list[str], subprocess.Popen]] = []
    deadline = time.time() + timeout
    while pending or running:
        while pending and len(running) < parallel:
            i, args = pending.pop(0)
            proc = subprocess.Popen([sys.executable, "-m", "lfdbench.cli", *args], cwd=cwd,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env=full_env)
            running.append((i, args, proc))
        i, args, proc = running.pop(0)
        out, err = proc.communicate(timeout=max(deadline - time.time(), 1))
        results[i] = subprocess.CompletedProcess(args, proc.returncode, out, err)
    return results  # type: ignore[return-value]


def register_plugins(monkeypatch, kind: str, classes: dict[str, type]):
    """Make ``classes`` (name -> class) registered ``kind`` plugins for one test.

    Forked job processes inherit the registration; subprocesses do not.
    """
    from lfdbench import registry

    real = registry._plugins

    def plugins(k: str):
        found = dict(real(k))
        if k == kind:
            found.update({n: registry.PluginInfo(kind, n, f"{c.__module__}:{c.__qualname__}",
                                                 "defined in a test", cls=c)
                          for n, c in classes.items()})
        return found

    plugins.cache_clear = real.cache_clear  # conftest clears the cache between tests
    monkeypatch.setattr(registry, "_plugins", plugins)


def process_children(pid: int) -> list[int]:
    """Direct children of ``pid`` (Linux /proc)."""
    kids = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                text = Path(f"/proc/{pid}/task/{tid}/children").read_text()
                kids += [int(c) for c in text.split()]
            except OSError:
                pass
    except OSError:
        pass
    return kids


def session_processes(sid: int) -> list[int]:
    """Live (non-zombie) processes in session ``sid``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z" and int(fields[3]) == sid:  # state, ppid, pgrp, session
            found.append(int(entry))
    return found


def main(argv: list[str]) -> int:
    if "--last" not in argv:
        code = subprocess.call([sys.executable, "-m", "pytest", "-q",
                                *[str(HERE / f) for f in TEST_FILES]], cwd=REPO)
        if code not in (0, 1):
            return code
    try:
        data = json.loads(CENSUS_FILE.read_text())
    except (OSError, ValueError):
        print(f"no census at {CENSUS_FILE}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in data.items() if not isinstance(v, dict)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
