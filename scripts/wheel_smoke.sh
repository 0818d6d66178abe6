#!/usr/bin/env bash
# Build a wheel from the repo, install it in a fresh virtual env whose dependencies come from
# the environment this script is run with (a venv or the system interpreter), and run
# lfdbench from outside the repo: the installed package must find its plugins and configs.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m build --wheel --no-isolation --outdir "$work/dist" "$repo" >"$work/build.log" 2>&1 \
    || { cat "$work/build.log"; exit 1; }
# setuptools' own warnings (deprecations, files left out of the package) fail the smoke test;
# "byte-compiling is disabled" only echoes PYTHONDONTWRITEBYTECODE
if grep -i "warning" "$work/build.log" | grep -qv "byte-compiling is disabled"; then
    grep -i "warning" "$work/build.log" | grep -v "byte-compiling is disabled"
    echo "wheel build printed warnings"; exit 1
fi
# `venv --system-site-packages` would see the base interpreter, not an active venv: point the
# new env at this interpreter's site-packages with a .pth file instead (their own .pth files,
# such as an editable install of this repo, are not run, so lfdbench comes from the wheel).
python3 -m venv "$work/venv"
smoke_site="$("$work/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
python3 -c 'import site, sys; print("\n".join(p for p in site.getsitepackages() + [site.getusersitepackages()] if p))' \
    > "$smoke_site/_lfdbench_smoke_deps.pth"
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
# lfdbench's SLURM launcher, found by Hydra's own plugin scan (before lfdbench.app registers it)
from hydra.core.plugins import Plugins
from hydra.plugins.launcher import Launcher
found = {f"{c.__module__}.{c.__name__}": c for c in Plugins.instance().discover(Launcher)}
ours = found.get("hydra_plugins.lfdbench_launcher.slurm_launcher.SlurmLauncher")
assert ours is not None, f"Hydra does not find lfdbench's SLURM launcher: {sorted(found)}"
assert sys.modules[ours.__module__].__file__.startswith(work), "launcher not from the wheel"
print("wheel imports from", list(lfdbench.__path__)[0])
PY
"$work/venv/bin/lfdbench" list
"$work/venv/bin/lfdbench" method=vfp task.horizon_factor=3 figures=false output_root="$work/out" >/dev/null
ls "$work"/out/vfp__lasa_Angle-v2/*/run.json >/dev/null
"$work/venv/bin/lfdbench" report "$work/out/vfp__lasa_Angle-v2" >/dev/null
# a sweep: lfdbench's sweeper (conf/hydra/sweeper/lfdbench.yaml) from the wheel
"$work/venv/bin/lfdbench" -m method=vfp task.shape=Angle,Line task.horizon_factor=3 figures=false \
    output_root="$work/out" name=sweep >/dev/null
[ "$(ls "$work"/out/sweep/*/run.json | wc -l)" -eq 2 ]
echo "wheel smoke test: 1 passed, 0 failed"
