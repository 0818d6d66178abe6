"""Which metrics changed between two result folders.

    python scripts/before_after.py OLD_DIR NEW_DIR

Reads every ``run.json`` under both folders, pairs runs by (method name, method
params, task name and params without the version, seed) and prints a markdown table of
every metric whose value changed (old, new, relative change), then counts of
unchanged metrics and of runs found in only one folder. Standalone: json and
pandas only.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pandas as pd


def _key(rec: dict) -> str:
    task = dict(rec.get("task") or {})
    params = dict(task.get("params") or {})
    params.pop("version", None)
    method = rec.get("method") or {}
    return json.dumps([method.get("name"), method.get("params") or {}, task.get("name"), params,
                       rec.get("seed")],
                      sort_keys=True, default=str)


def _label(rec: dict) -> str:
    task = rec.get("task") or {}
    return f"{(rec.get('method') or {}).get('name')} / {task.get('id')} / seed {rec.get('seed')}"


def load(folder) -> dict[str, dict]:
    """Run records under ``folder`` keyed by their pairing key (later files win a tie)."""
    runs = {}
    for path in sorted(Path(folder).rglob("run.json")):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict) and isinstance(rec.get("metrics"), dict):
            runs[_key(rec)] = rec
    return runs


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return a == b or (isinstance(a, float) and isinstance(b, float)
                          and math.isnan(a) and math.isnan(b))
    return a == b


def _relative(a, b):
    if isinstance(a, bool) or isinstance(b, bool):
        return None
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and a != 0 and math.isfinite(a):
        return (b - a) / abs(a)
    return None


def compare(old_dir, new_dir) -> tuple[pd.DataFrame, dict]:
    """Changed metrics as a table, and counts (unchanged, paired runs, unpaired)."""
    old, new = load(old_dir), load(new_dir)
    rows, unchanged = [], 0
    for key in sorted(set(old) & set(new)):
        mo, mn = old[key]["metrics"], new[key]["metrics"]
        for name in sorted(set(mo) | set(mn)):
            a, b = mo.get(name), mn.get(name)
            if _same(a, b):
                unchanged += 1
                continue
            rel = _relative(a, b)
            rows.append({"run": _label(new[key]), "metric": name, "old": a, "new": b,
                         "relative change": "" if rel is None else f"{rel:+.3%}"})
    counts = {"unchanged": unchanged, "changed": len(rows), "paired runs": len(set(old) & set(new)),
              "only in old": len(set(old) - set(new)), "only in new": len(set(new) - set(old))}
    return pd.DataFrame(rows, columns=["run", "metric", "old", "new", "relative change"]), counts


def to_markdown(table: pd.DataFrame, counts: dict) -> str:
    lines = ["| run | metric | old | new | relative change |", "|---|---|---|---|---|"]
    for r in table.itertuples(index=False):
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} |")
    lines += ["", ", ".join(f"{k}: {v}" for k, v in counts.items())]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    print(to_markdown(*compare(*argv)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
