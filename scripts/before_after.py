"""Which metrics changed between two result folders.

    python scripts/before_after.py OLD_DIR NEW_DIR [--title TEXT] [--ignore-param NAME ...]

Reads every ``run.json`` under both folders, pairs runs by (method name, method
params, task name and params without the version, seed) and prints a markdown table of
every metric whose value changed by more than a relative 1e-6 (old, new, relative
change), then counts of unchanged metrics and of runs found in only one folder.
``--ignore-param NAME`` leaves the method parameter NAME out of the pairing (a parameter
added to a method after the old records were made, whose default does not change them).
Wall-clock timings (TrainingTime, IntegrationSpeed) are not compared: they change with
every run. Standalone: json and pandas only.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pandas as pd


def _key(rec: dict, ignore: tuple[str, ...] = ()) -> str:
    task = dict(rec.get("task") or {})
    params = dict(task.get("params") or {})
    params.pop("version", None)
    method = rec.get("method") or {}
    method_params = {k: v for k, v in (method.get("params") or {}).items() if k not in ignore}
    return json.dumps([method.get("name"), method_params, task.get("name"), params,
                       rec.get("seed")],
                      sort_keys=True, default=str)


def _label(rec: dict) -> str:
    task = rec.get("task") or {}
    return f"{(rec.get('method') or {}).get('name')} / {task.get('id')} / seed {rec.get('seed')}"


def load(folder, ignore: tuple[str, ...] = ()) -> dict[str, dict]:
    """Run records under ``folder`` keyed by their pairing key (later files win a tie)."""
    runs = {}
    for path in sorted(Path(folder).rglob("run.json")):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict) and isinstance(rec.get("metrics"), dict):
            runs[_key(rec, ignore)] = rec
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


TIMINGS = ("TrainingTime", "IntegrationSpeed")


def compare(old_dir, new_dir, rtol: float = 1e-6, skip: tuple[str, ...] = TIMINGS,
            ignore: tuple[str, ...] = ()) -> tuple[pd.DataFrame, dict]:
    """Changed metrics as a table, and counts (unchanged, paired runs, unpaired)."""
    old, new = load(old_dir, ignore), load(new_dir, ignore)
    rows, unchanged = [], 0
    for key in sorted(set(old) & set(new)):
        mo, mn = old[key]["metrics"], new[key]["metrics"]
        for name in sorted(set(mo) | set(mn)):
            if name in skip:
                continue
            a, b = mo.get(name), mn.get(name)
            rel = _relative(a, b)
            if _same(a, b) or (rel is not None and abs(rel) <= rtol):
                unchanged += 1
                continue
            rows.append({"run": _label(new[key]), "metric": name, "old": a, "new": b,
                         "relative change": "" if rel is None else f"{rel:+.3%}"})
    counts = {"unchanged": unchanged, "changed": len(rows), "paired runs": len(set(old) & set(new)),
              "only in old": len(set(old) - set(new)), "only in new": len(set(new) - set(old))}
    return pd.DataFrame(rows, columns=["run", "metric", "old", "new", "relative change"]), counts


def _cell(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def to_markdown(table: pd.DataFrame, counts: dict) -> str:
    lines = ["| run | metric | old | new | relative change |", "|---|---|---|---|---|"]
    for r in table.itertuples(index=False):
        lines.append(f"| {r[0]} | {r[1]} | {_cell(r[2])} | {_cell(r[3])} | {r[4]} |")
    lines += ["", ", ".join(f"{k}: {v}" for k, v in counts.items())]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    title = None
    if "--title" in argv:
        i = argv.index("--title")
        title = argv[i + 1]
        del argv[i:i + 2]
    ignore = []
    while "--ignore-param" in argv:
        i = argv.index("--ignore-param")
        ignore.append(argv[i + 1])
        del argv[i:i + 2]
    if len(argv) != 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    text = to_markdown(*compare(*argv, ignore=tuple(ignore)))
    if title:
        flags = "".join(f" --ignore-param {name}" for name in ignore)
        text = (f"# {title}\n\nMade by `python scripts/before_after.py {argv[0]} {argv[1]}{flags}`: every "
                "metric that moved by more than a relative 1e-6 between the two sets of run "
                "records (timings not compared).\n\n" + text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
