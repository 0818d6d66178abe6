"""In-process triage of mutants (issue #20): a quick check, not mutmut's figure.

    python scripts/mutation_triage.py MODULE FUNCTION TEST_FILE [--skip TEST ...] [--only N,N]

e.g. ``python scripts/mutation_triage.py lfdbench.metrics x_dtw_lower_bound tests/test_metrics.py``.
Imports the mutated copy in ``mutants/`` (left by scripts/mutation_test.sh) once and, for
each mutant of FUNCTION, makes it the active one (mutmut's trampoline) and calls the test
functions of TEST_FILE directly, in name order, until one fails; prints the survivors.
Seconds instead of a pytest session per mutant, so it suits a loaded machine, but it knows
only plain tests, ``pytest.mark.parametrize`` and the ``monkeypatch`` fixture (others are
skipped and listed), and runs no other test file: a survivor here may still be killed by
mutmut's selection; a kill here is a kill there. The tests must pass with no mutant active
(checked first).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import inspect
import os
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _calls(test_module, skip):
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
        if wanted - {"monkeypatch"}:
            unsupported.append(name)
            continue
        for kw in argsets:
            def call(fn=fn, kw=kw, mp="monkeypatch" in wanted):
                if not mp:
                    return fn(**kw)
                patch = pytest.MonkeyPatch()
                try:
                    fn(monkeypatch=patch, **kw)
                finally:
                    patch.undo()
            out.append((name, call))
    return out, unsupported


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module")
    ap.add_argument("function")
    ap.add_argument("test_file")
    ap.add_argument("--skip", nargs="*", default=[])
    ap.add_argument("--only", default="")
    args = ap.parse_args(argv)
    mutants = REPO / "mutants"
    if not mutants.is_dir():
        sys.exit("no mutants/: run scripts/mutation_test.sh first")
    sys.path.insert(0, str(mutants))
    os.chdir(mutants)
    from mutmut.mutation.trampoline import set_mutant_under_test

    mod = importlib.import_module(args.module)
    assert Path(mod.__file__).resolve().is_relative_to(mutants.resolve()), mod.__file__
    spec = importlib.util.spec_from_file_location("_triaged_tests", REPO / args.test_file)
    tests = importlib.util.module_from_spec(spec)
    sys.path.insert(1, str((REPO / args.test_file).parent))
    spec.loader.exec_module(tests)
    calls, unsupported = _calls(tests, set(args.skip))
    if unsupported:
        print("not run (fixtures):", ", ".join(unsupported))
    set_mutant_under_test("")
    for _, call in calls:
        call()  # the tests pass with no mutant active
    names = sorted(set(re.findall(rf"def ({re.escape(args.function)}__mutmut_\d+)\(",
                                  Path(mod.__file__).read_text())),
                   key=lambda s: int(s.rsplit("_", 1)[1]))
    only = set(args.only.split(",")) - {""}
    survivors = []
    for n in names:
        if only and n.rsplit("_", 1)[1] not in only:
            continue
        set_mutant_under_test(f"{args.module}.{n}")
        try:
            for _, call in calls:
                call()
        except (Exception, pytest.fail.Exception):  # any failure of a test kills the mutant
            continue
        finally:
            set_mutant_under_test("")
        survivors.append(n)
        print("survived", f"{args.module}.{n}", flush=True)
    print(f"{len(names) if not only else len(only)} mutants, {len(survivors)} survived")


if __name__ == "__main__":
    main()
