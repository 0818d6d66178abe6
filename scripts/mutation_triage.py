"""In-process triage of mutants (issue #20): a quick check, not mutmut's figure.

    python scripts/mutation_triage.py MODULE FUNCTION TEST_FILE [--skip TEST ...] [--only N,N]

e.g. ``python scripts/mutation_triage.py lfdbench.metrics x_dtw_lower_bound tests/test_metrics.py``.
Imports the mutated copy in ``mutants/`` (left by scripts/mutation_test.sh) once, copies the
current tests/ there (as scripts/mutation_recheck.sh does; its conftest.py then points
``lfdbench.tasks`` / ``lfdbench.methods`` at the mutated plugins) and, for each mutant of
FUNCTION, makes it the active one (mutmut's trampoline) and calls the test functions of
TEST_FILE directly, in name order, until one fails; prints the survivors. Seconds instead of
a pytest session per mutant, so it suits a loaded machine, but it knows only plain tests,
``pytest.mark.parametrize``, ``monkeypatch`` and the fixtures TEST_FILE itself defines
(module-scoped ones computed once per mutant, as pytest computes them once per run of the
file; others are skipped and listed), and runs no other test file. So a kill here is a kill
by ``mutation_recheck.sh`` on TEST_FILE (pytest on the whole file, same tests, same
fixtures), and, for a function no module-scoped fixture calls, a kill by mutmut's run; a
survivor here may still be killed by another test file. The tests must pass with no mutant
active (checked first).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import inspect
import os
import re
import shutil
import signal
import sys
from pathlib import Path

import pytest
from _pytest.fixtures import FixtureFunctionDefinition

REPO = Path(__file__).resolve().parents[1]


class _Timeout(Exception):
    """A mutant ran past --timeout (counted as killed, as mutmut counts a timeout)."""


def _on_alarm(signum, frame):
    raise _Timeout


class _Fixtures:
    """The test module's own fixtures (``@pytest.fixture`` in TEST_FILE) and ``monkeypatch``.

    Module-scoped ones are computed once per mutant, as pytest does once per run of the
    file (a mutant of a function a module-scoped fixture calls is seen by every test using
    it, which mutmut's per-test selection misses: tests/MUTATIONS.md, "Fixtures");
    function-scoped ones once per test. Generator fixtures are torn down after the test /
    the mutant.
    """

    def __init__(self, test_module):
        self.defs = {name: obj for name, obj in vars(test_module).items()
                     if isinstance(obj, FixtureFunctionDefinition)}
        self.module_cache, self.module_teardown = {}, []

    def known(self, name):
        if name == "monkeypatch":
            return True
        if name not in self.defs:
            return False
        fn = self.defs[name]._get_wrapped_function()
        return all(self.known(p) for p in inspect.signature(fn).parameters)

    def get(self, name, function_cache, function_teardown):
        if name == "monkeypatch":
            if name not in function_cache:
                patch = pytest.MonkeyPatch()
                function_cache[name] = patch
                function_teardown.append(patch.undo)
            return function_cache[name]
        definition = self.defs[name]
        module_scoped = definition._fixture_function_marker.scope == "module"
        cache = self.module_cache if module_scoped else function_cache
        teardown = self.module_teardown if module_scoped else function_teardown
        if name not in cache:
            fn = definition._get_wrapped_function()
            kw = {p: self.get(p, function_cache, function_teardown)
                  for p in inspect.signature(fn).parameters}
            value = fn(**kw)
            if inspect.isgenerator(value):
                gen, value = value, next(value)
                teardown.append(lambda gen=gen: next(gen, None))
            cache[name] = value
        return cache[name]

    def end_mutant(self):
        """Tear down the module-scoped fixtures (the next mutant computes them anew)."""
        for undo in reversed(self.module_teardown):
            undo()
        self.module_cache, self.module_teardown = {}, []


def _calls(test_module, skip, fixtures):
    """(name, zero-argument callable) for every test the triage can run."""
    out, unsupported = [], []
    for name, fn in sorted(vars(test_module).items()):
        if not name.startswith("test_") or not callable(fn) or name in skip:
            continue
        params = [m for m in getattr(fn, "pytestmark", []) if m.name == "parametrize"]
        argsets = [{}]
        for m in params:
            names = [n.strip() for n in m.args[0].split(",")]
            values = [v if len(names) > 1 else (v,) for v in m.args[1]]
            argsets = [dict(a, **dict(zip(names, v))) for a in argsets for v in values]
        wanted = set(inspect.signature(fn).parameters) - set(argsets[0])
        if not all(fixtures.known(w) for w in wanted):
            unsupported.append(name)
            continue
        for kw in argsets:
            def call(fn=fn, kw=kw, wanted=tuple(sorted(wanted))):
                cache, teardown = {}, []
                try:
                    fn(**kw, **{w: fixtures.get(w, cache, teardown) for w in wanted})
                finally:
                    for undo in reversed(teardown):
                        undo()
            out.append((name, call))
    return out, unsupported


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module")
    ap.add_argument("function")
    ap.add_argument("test_file")
    ap.add_argument("--skip", nargs="*", default=[])
    ap.add_argument("--only", default="")
    ap.add_argument("--timeout", type=float, default=300.0,
                    help="seconds per mutant; longer counts as killed (mutmut: timeout)")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGALRM, _on_alarm)
    mutants = REPO / "mutants"
    if not mutants.is_dir():
        sys.exit("no mutants/: run scripts/mutation_test.sh first")
    sys.path.insert(0, str(mutants))
    os.chdir(mutants)
    from mutmut.mutation.trampoline import set_mutant_under_test

    mod = importlib.import_module(args.module)
    assert Path(mod.__file__).resolve().is_relative_to(mutants.resolve()), mod.__file__
    # the current tests, run from the copy (as scripts/mutation_recheck.sh does), so that
    # tests/conftest.py aliases lfdbench.tasks / lfdbench.methods to the mutated plugins
    for f in (REPO / "tests").glob("*.py"):
        shutil.copy2(f, mutants / "tests" / f.name)
    set_mutant_under_test("")  # the alias is installed only under MUTANT_UNDER_TEST
    test_path = mutants / args.test_file
    sys.path.insert(1, str(test_path.parent))
    for name, path in (("conftest", test_path.parent / "conftest.py"),
                       ("_triaged_tests", test_path)):
        spec = importlib.util.spec_from_file_location(name, path)
        tests = importlib.util.module_from_spec(spec)
        sys.modules[name] = tests
        spec.loader.exec_module(tests)
    parent = args.module.rpartition(".")[0]
    if args.module.split(".")[0] in ("tasks", "methods") and "lfdbench." + parent in sys.modules:
        assert sys.modules["lfdbench." + parent] is sys.modules[parent], "plugin alias not installed"
    fixtures = _Fixtures(tests)
    calls, unsupported = _calls(tests, set(args.skip), fixtures)
    if unsupported:
        print("not run (fixtures):", ", ".join(unsupported))
    for _, call in calls:
        call()  # the tests pass with no mutant active
    fixtures.end_mutant()
    names = sorted(set(re.findall(rf"def ({re.escape(args.function)}__mutmut_\d+)\(",
                                  Path(mod.__file__).read_text())),
                   key=lambda s: int(s.rsplit("_", 1)[1]))
    only = set(args.only.split(",")) - {""}
    survivors = []
    for n in names:
        if only and n.rsplit("_", 1)[1] not in only:
            continue
        set_mutant_under_test(f"{args.module}.{n}")
        signal.setitimer(signal.ITIMER_REAL, args.timeout)
        try:
            for _, call in calls:
                call()
        except _Timeout:
            print("timeout ", f"{args.module}.{n}", flush=True)
            continue
        except (Exception, pytest.fail.Exception):  # any failure of a test kills the mutant
            continue
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            fixtures.end_mutant()
            set_mutant_under_test("")
        survivors.append(n)
        print("survived", f"{args.module}.{n}", flush=True)
    print(f"{len(names) if not only else len(only)} mutants, {len(survivors)} survived")


if __name__ == "__main__":
    main()
