#!/usr/bin/env bash
# Mutation testing on demand (issue #20); not part of CI.
#
#   scripts/mutation_test.sh [MUTANT_GLOB] [MAX_CHILDREN]
#
# MUTANT_GLOB picks the mutants to run by mutmut's names (module path + function), e.g.
#   "lfdbench.metrics.*"      (default: one small file, a few minutes on 2 cores)
#   "lfdbench.integrate.*"    "lfdbench.runner.*"
#   "*"                       everything in [tool.mutmut] only_mutate (slow: hours)
# The files and the test selection are configured in pyproject.toml, [tool.mutmut].
#
# Prints the kill rate (killed / (killed + survived); timeouts and segfaults count as killed,
# as mutmut does) and the surviving mutants; `mutmut show NAME` prints a survivor's diff.
#
# Known limit: plugins (tasks/lasa/, methods/polyfield/ with the certificate) are imported by
# the tests as lfdbench.tasks / lfdbench.methods, which the editable install maps to the repo's
# folders, not to mutmut's mutants/ copy; their mutants would all "survive" for that reason
# alone. scripts/issue20_bugs.py replays hand-made bugs there instead (tests/MUTATIONS.md).
set -euo pipefail
cd "$(dirname "$0")/.."
GLOB="${1:-lfdbench.metrics.*}"
CHILDREN="${2:-2}"
PY="${PYTHON:-python}"
command -v mutmut >/dev/null || { echo "mutmut not installed: pip install -e '.[mutation]'" >&2; exit 2; }
export MPLBACKEND=Agg
rm -rf mutants
mutmut run --max-children "$CHILDREN" "$GLOB" || true   # exits non-zero when mutants survive
mutmut results --all true > mutants/results.txt 2>/dev/null || mutmut results > mutants/results.txt
"$PY" - "$GLOB" <<'EOF'
import fnmatch, re, sys
glob = sys.argv[1]
counts, survivors = {}, []
for line in open("mutants/results.txt"):
    m = re.match(r"\s*(\S+): (.+)$", line)
    if not m or not fnmatch.fnmatch(m.group(1), glob):
        continue
    name, status = m.group(1), m.group(2).strip()
    counts[status] = counts.get(status, 0) + 1
    if status == "survived":
        survivors.append(name)
killed = sum(v for k, v in counts.items() if k in ("killed", "timeout", "segfault"))
total = killed + counts.get("survived", 0)
print("mutants by status:", dict(sorted(counts.items())))
if total:
    print(f"kill rate: {killed}/{total} = {100 * killed / total:.1f}% ({glob})")
print("survivors:" if survivors else "no survivors")
for s in survivors:
    print("  ", s)
EOF
