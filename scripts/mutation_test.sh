#!/usr/bin/env bash
# Mutation testing on demand (issue #20); not part of CI.
#
#   scripts/mutation_test.sh [FILE ...]
#
# FILE is a source file named in [tool.mutmut] only_mutate (pyproject.toml), e.g.
#   lfdbench/metrics.py  lfdbench/integrate.py  lfdbench/runner.py
#   tasks/lasa/task.py   methods/polyfield/certificate.py
# (default: all of them; slow: hours on 2 cores). Each file becomes one mutmut glob
# (lfdbench/metrics.py -> "lfdbench.metrics.*"); a FILE may also be given as such a glob
# ("lfdbench.runner.x__job_*" for some functions only).
#
# Environment: MAX_CHILDREN (default 1: the machine is shared), FRESH=1 to delete mutants/
# first (default: keep it, mutmut then re-runs only what changed), NICE (default 10).
#
# Prints, per file, the kill rate (killed / (killed + survived); timeouts and segfaults count
# as killed, as mutmut does; "no tests" mutants count as survivors) and the surviving mutants;
# `mutmut show NAME` prints a survivor's diff. The plugins (tasks/, methods/) are scored
# through the test-only import alias in tests/conftest.py (_MutantPluginAlias).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python}"
CHILDREN="${MAX_CHILDREN:-1}"
command -v mutmut >/dev/null || { echo "mutmut not installed: pip install -e '.[mutation]'" >&2; exit 2; }
if [ "$#" -eq 0 ]; then
    set -- lfdbench/metrics.py lfdbench/integrate.py lfdbench/runner.py tasks/lasa/task.py \
           methods/polyfield/certificate.py
fi
GLOBS=()
for f in "$@"; do
    case "$f" in
        *.py) g="${f%.py}"; GLOBS+=("${g//\//.}.*") ;;
        *) GLOBS+=("$f") ;;
    esac
done
export MPLBACKEND=Agg
[ "${FRESH:-0}" = 1 ] && rm -rf mutants
start=$(date +%s)
nice -n "${NICE:-10}" mutmut run --max-children "$CHILDREN" "${GLOBS[@]}" || true  # non-zero when mutants survive
echo "mutmut run took $(( $(date +%s) - start )) s"
mutmut results --all true > mutants/results.txt 2>/dev/null || mutmut results > mutants/results.txt
"$PY" - "${GLOBS[@]}" <<'EOF'
import fnmatch, re, sys
globs = sys.argv[1:]
counts = {g: {} for g in globs}
survivors = {g: [] for g in globs}
for line in open("mutants/results.txt"):
    m = re.match(r"\s*(\S+): (.+)$", line)
    if not m:
        continue
    name, status = m.group(1), m.group(2).strip()
    for g in globs:
        if fnmatch.fnmatch(name, g):
            counts[g][status] = counts[g].get(status, 0) + 1
            if status in ("survived", "no tests"):
                survivors[g].append(name)
            break
for g in globs:
    c = counts[g]
    killed = sum(v for k, v in c.items() if k in ("killed", "timeout", "segfault"))
    total = killed + c.get("survived", 0) + c.get("no tests", 0)
    print(f"\n== {g}: mutants by status {dict(sorted(c.items()))}")
    if total:
        print(f"kill rate: {killed}/{total} = {100 * killed / total:.1f}%"
              + (f" ({c['not checked']} not checked)" if c.get("not checked") else ""))
    for s in survivors[g]:
        print("  ", s)
EOF
