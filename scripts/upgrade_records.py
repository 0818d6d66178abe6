"""Add the plugins' self-description to run records written before lfdbench recorded it.

Since the plugin boundary (lfdbench 0.1, record schema unchanged) every run record carries
what the report needs to print it: ``method.display_name``, ``method.order`` and
``method.citations``, the task's ``metrics`` (unit, scale, direction), ``table_note``,
``reference`` table, ``citations`` and ``data_licence``, and the run's ``exit_code``. Older records lack them. This script fills them in from the plugins as they
are installed now, changes nothing else (no metric, parameter or timing), and says so in
the record under ``upgraded``. Records that already have every field are left untouched.

    python scripts/upgrade_records.py results/lasa_all [more folders ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lfdbench import registry
from lfdbench.citations import plugin_citations
from lfdbench.records import atomic_write_json, now_iso
from lfdbench.runner import exit_code_for


def upgrade(rec: dict) -> list[str]:
    """Fill in the missing description fields of one record; return the fields added."""
    added = []
    method, task = rec.get("method") or {}, rec.get("task") or {}
    if "display_name" not in method:
        cls = registry.get_class("method", method["name"])
        method.update(display_name=cls.label(), order=cls.order)
        added += ["method.display_name", "method.order"]
    if "citations" not in method:
        method["citations"] = plugin_citations(registry.get_class("method", method["name"]))
        added.append("method.citations")
    described = registry.make("task", task["name"], task.get("params") or {}).describe()
    for key, value in described.items():
        if key not in task:
            task[key] = value
            added.append(f"task.{key}")
    if "exit_code" not in rec:
        rec["exit_code"] = exit_code_for(rec.get("failure_kind") if rec.get("status") == "failed"
                                         else None)
        added.append("exit_code")
    if added:
        rec["upgraded"] = {"by": "scripts/upgrade_records.py", "at": now_iso(), "added": added}
    return added


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    args = parser.parse_args(argv)
    changed = 0
    for folder in args.folders:
        for path in sorted(folder.rglob("run.json")):
            rec = json.loads(path.read_text())
            if upgrade(rec):
                atomic_write_json(path, rec)
                changed += 1
    print(f"upgraded {changed} record(s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
