#!/usr/bin/env bash
# Set up lfdbench with its test dependencies and run the whole test suite,
# then check that a wheel built from this repo works in a fresh virtual env.
# Where it can (root with apt-get, or SLURM already installed) it starts the local
# single-node SLURM cluster for tests/test_slurm.py and stops it again at the end if it
# started it; elsewhere those tests skip.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet -e '.[test,neural]'
if bash scripts/slurm_local.sh status >/dev/null 2>&1; then
    echo "local SLURM already up: tests/test_slurm.py uses it"
elif { [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; } || command -v slurmctld >/dev/null; then
    if bash scripts/slurm_local.sh start; then
        trap 'bash scripts/slurm_local.sh stop' EXIT
    else
        echo "SLURM could not start: its tests will skip"
    fi
else
    echo "no local SLURM (needs root and apt-get): tests/test_slurm.py will skip"
fi
python3 -m pytest -q --durations=15 "$@"  # the 15 slowest tests at the end: where the suite's time goes
bash scripts/wheel_smoke.sh
