"""``lfdbench publish OUTPUT_DIR results/NAME``: the explicit step that puts results in results/.

Reproduction scripts and sweeps write to ``outputs/``; publishing copies the
finished run folders (those with a complete ``run.json``) and the sweep's
manifest into the destination, keeps what is hand-written there
(``explanations.yaml``), rebuilds the pages from the records and rewrites the
index of the destination's parent. Nothing under ``results/`` changes otherwise.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from .errors import ConfigError

KEEP = ("explanations.yaml",)


def publish(source: Path, dest: Path, *, replace: bool = False) -> list[str]:
    """Copy ``source``'s finished runs into ``dest`` and report it; return what was done."""
    from .hydra_callbacks import MANIFEST
    from .report import write_index, write_report
    from .runner import finished_record

    source, dest = Path(source), Path(dest)
    if not source.is_dir():
        raise ConfigError(f"no such folder: {source}")
    if source.resolve() == dest.resolve():
        raise ConfigError(f"{source} is already the destination")
    runs = [p.parent for p in sorted(source.glob("*/run.json")) if finished_record(p.parent)]
    if not runs:
        raise ConfigError(f"no finished run records (run.json) in {source}; nothing to publish")
    dest.mkdir(parents=True, exist_ok=True)
    done = []
    if replace:
        names = {p.name for p in runs}
        for old in sorted(p.parent for p in dest.glob("*/run.json")):
            if old.name not in names:
                shutil.rmtree(old)
                done.append(f"removed {old}")
    for run in runs:
        target = dest / run.name
        tmp = dest / f".{run.name}.publishing"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(run, tmp, ignore=shutil.ignore_patterns(".*.tmp"))
        if target.exists():
            shutil.rmtree(target)
        tmp.rename(target)
    done.append(f"copied {len(runs)} run folder(s) from {source} to {dest}")
    for name in (MANIFEST, "multirun.yaml"):
        if (source / name).is_file():
            shutil.copy2(source / name, dest / name)
    manifest = dest / MANIFEST
    if manifest.is_file():  # say where the runs were made
        try:
            made = json.loads(manifest.read_text())
            made["published_from"] = str(source)
            manifest.write_text(json.dumps(made, indent=2) + "\n")
        except ValueError:
            pass
    for name in KEEP:
        if (source / name).is_file() and not (dest / name).is_file():
            shutil.copy2(source / name, dest / name)
    for path in write_report(dest):
        done.append(f"wrote {path}")
    done.append(f"wrote {write_index(dest.parent)}")
    return done
