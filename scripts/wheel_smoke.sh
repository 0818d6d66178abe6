#!/usr/bin/env bash
# Build a wheel from the repo, install it in a fresh virtual env (dependencies
# from the already-installed environment), and run lfdbench from outside the
# repo: the installed package must find its plugins and its Hydra configs.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m build --wheel --no-isolation --outdir "$work/dist" "$repo" >/dev/null
python3 -m venv --system-site-packages "$work/venv"
"$work/venv/bin/python" -m pip install --quiet --no-deps --no-index "$work"/dist/lfdbench-*.whl
cd "$work"
"$work/venv/bin/python" - "$work" <<'PY'
import sys
from importlib import resources
work = sys.argv[1]
import lfdbench, lfdbench.methods, lfdbench.tasks, lfdbench.conf
for mod in (lfdbench, lfdbench.methods, lfdbench.tasks, lfdbench.conf):
    where = list(getattr(mod, "__path__", [mod.__file__]))[0]
    assert where.startswith(work), f"{mod.__name__} imported from {where}, not from the wheel"
assert resources.files("lfdbench.conf").joinpath("config.yaml").is_file()
print("wheel imports from", list(lfdbench.__path__)[0])
PY
"$work/venv/bin/lfdbench" list
"$work/venv/bin/lfdbench" method=vfp task.horizon_factor=3 figures=false output_root="$work/out" >/dev/null
ls "$work"/out/vfp__lasa_Angle-v2/*/run.json >/dev/null
"$work/venv/bin/lfdbench" report "$work/out/vfp__lasa_Angle-v2" >/dev/null
echo "wheel smoke test: 1 passed, 0 failed"
