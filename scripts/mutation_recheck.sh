#!/usr/bin/env bash
# Re-test named mutants against the current tests, without a new mutmut run (issue #20).
#
#   scripts/mutation_recheck.sh TEST_FILE[,TEST_FILE...] MUTANT_NAME...
#
# Uses the mutated copy mutmut left in mutants/ (after scripts/mutation_test.sh): copies the
# current tests/ there and runs the given test files once per mutant with MUTANT_UNDER_TEST
# set, as mutmut does. Prints "killed" or "survived" per mutant. Meant for checking that new
# tests kill the survivors of the last run; the figures quoted come from mutation_test.sh.
# COPY_TO=DIR works in DIR/mutants instead, a fresh copy of mutants/ (the folder must be
# called mutants for tests/conftest.py's plugin alias), so a mutmut run going on in mutants/
# (it collects tests/ anew for each mutant) is left alone.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -d mutants ] || { echo "no mutants/: run scripts/mutation_test.sh first" >&2; exit 2; }
WORK=mutants
if [ -n "${COPY_TO:-}" ]; then
    WORK="$COPY_TO/mutants"
    rm -rf "$WORK" && mkdir -p "$COPY_TO" && cp -a mutants "$WORK"
fi
IFS=, read -r -a FILES <<< "$1"; shift
PY="${PYTHON:-python}"
cp tests/*.py "$WORK"/tests/
cd "$WORK"
export MPLBACKEND=Agg
for name in "$@"; do
    if MUTANT_UNDER_TEST="$name" nice -n "${NICE:-10}" "$PY" -m pytest -x -q -p no:cacheprovider \
            "${FILES[@]}" >/dev/null 2>&1; then
        echo "survived $name"
    else
        echo "killed   $name"
    fi
done
