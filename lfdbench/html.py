"""A static, self-contained results page per folder (``index.html``), and an index of them.

The page holds the folder's tables (sortable by clicking a header: a few lines
of inline JavaScript, no network), every run with failed ones marked and their
reason, each run's figures (relative links to its PNGs), and the provenance:
the commands that made the folder, their wall time and machine (from
``.lfdbench_sweep.json``), and the versions and machines the records name.
Everything comes from the run records; nothing is fetched.
"""

from __future__ import annotations

import json
import os
from html import escape
from pathlib import Path

CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em auto;max-width:1200px;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.6em 0;font-size:13px}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right;vertical-align:top}
th{background:#f2f2f2;cursor:pointer;user-select:none;position:sticky;top:0}
th.sorted-asc::after{content:" \\25B2"}th.sorted-desc::after{content:" \\25BC"}
td:first-child,th:first-child{text-align:left}
tr.failed td{background:#fde8e8}tr.skipped td{background:#f4f4d8}
span.failed{color:#b00;font-weight:bold}
.runs{display:flex;flex-wrap:wrap;gap:12px}
.run{border:1px solid #ddd;padding:6px;max-width:360px}
.run.failed{border-color:#d66;background:#fff5f5}
.run img{width:170px;height:auto;border:1px solid #eee}
code{background:#f5f5f5;padding:0 3px}.muted{color:#666}
.wrap{overflow-x:auto;max-width:100%}td.text{text-align:left;max-width:320px}
"""

JS = """
function lfdSort(th){
  var table=th.closest('table'), body=table.tBodies[0], idx=Array.prototype.indexOf.call(th.parentNode.children, th);
  var asc=!th.classList.contains('sorted-asc');
  Array.prototype.forEach.call(th.parentNode.children, function(h){h.classList.remove('sorted-asc','sorted-desc');});
  th.classList.add(asc?'sorted-asc':'sorted-desc');
  var rows=Array.prototype.slice.call(body.rows);
  function key(r){var c=r.cells[idx]; var v=c.getAttribute('data-v'); if(v===null) v=c.textContent.trim();
    var n=parseFloat(v); return isNaN(n)?{s:v.toLowerCase()}:{n:n};}
  rows.sort(function(a,b){var x=key(a),y=key(b);
    if(x.n!==undefined&&y.n!==undefined) return asc?x.n-y.n:y.n-x.n;
    if(x.n!==undefined) return -1; if(y.n!==undefined) return 1;
    return asc?x.s.localeCompare(y.s):y.s.localeCompare(x.s);});
  rows.forEach(function(r){body.appendChild(r);});
}
document.addEventListener('click', function(e){var th=e.target.closest('th'); if(th&&th.closest('table.sortable')) lfdSort(th);});
window.addEventListener('load', function(){
  // a tiny self-test hook: what rendered (read by tests through the DOM)
  var imgs=Array.prototype.map.call(document.images, function(i){return i.naturalWidth;});
  document.documentElement.setAttribute('data-selftest', JSON.stringify({
    tables: document.querySelectorAll('table').length,
    rows: document.querySelectorAll('tbody tr').length,
    failed: document.querySelectorAll('tr.failed').length,
    images: imgs.length, broken: imgs.filter(function(w){return !w;}).length}));
});
"""


def _rel(target: Path, start: Path) -> str:
    return Path(os.path.relpath(Path(target).resolve(), Path(start).resolve())).as_posix()


def _table(df, sortable: bool = True, row_classes=None, numbers=None, text_columns=()) -> str:
    """A DataFrame as an HTML table (the index as the first column)."""
    head = "".join(f"<th>{escape(str(c))}</th>" for c in [df.index.name or ""] + list(df.columns))
    rows = []
    for i, (idx, row) in enumerate(df.iterrows()):
        cls = f' class="{row_classes[i]}"' if row_classes and row_classes[i] else ""
        cells = [f"<td>{idx if isinstance(idx, _Raw) else escape(str(idx))}</td>"]
        for j, v in enumerate(row.tolist()):
            num = numbers[i][j] if numbers is not None else None
            attr = f' data-v="{num!r}"' if isinstance(num, (int, float)) and num == num else ""
            text = v if isinstance(v, _Raw) else escape(str(v))
            if text_columns and df.columns[j] in text_columns:
                attr += ' class="text"'
            cells.append(f"<td{attr}>{text}</td>")
        rows.append(f"<tr{cls}>{''.join(cells)}</tr>")
    cls = ' class="sortable"' if sortable else ""
    return (f'<div class="wrap"><table{cls}><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table></div>")


class _Raw(str):
    """Already-escaped HTML."""


def _provenance(folder: Path, records: list[dict]) -> str:
    parts = []
    manifest = folder / ".lfdbench_sweep.json"
    if manifest.is_file():
        try:
            latest = json.loads(manifest.read_text())
        except ValueError:
            latest = {}
        items = []
        for made in (latest.get("earlier") or []) + [latest]:
            if not made.get("command"):
                continue
            box = made.get("machine") or {}
            took = ""
            if made.get("wall_s") is not None:
                took = (f"; {made['wall_s'] / 60:.1f} min wall with {made.get('workers') or 1} "
                        f"worker(s) on {escape(str(box.get('cpu', '?')))}, "
                        f"{box.get('logical_cores', '?')} cores")
            items.append(f"<li><code>{escape(str(made['command']))}</code> "
                         f"<span class=muted>(started {escape(str(made.get('started', '?')))}"
                         f"{took}; {made.get('n_jobs', '?')} jobs)</span></li>")
        if items:
            parts.append("<p>Made by:</p><ul>" + "".join(items) + "</ul>")
    envs = {}
    for rec in records:
        env = rec.get("environment") or {}
        git = env.get("git") or {}
        key = json.dumps([env.get("processor"), env.get("cpu_count"), env.get("python"),
                          git.get("commit"), git.get("dirty"), env.get("packages")],
                         sort_keys=True, default=str)
        envs.setdefault(key, [env, 0])[1] += 1
    for env, n in envs.values():
        git = env.get("git") or {}
        pk = env.get("packages") or {}
        versions = ", ".join(f"{k} {v}" for k, v in pk.items() if v)
        parts.append(f"<p>{n} run(s) on {escape(str(env.get('processor')))}, "
                     f"{env.get('cpu_count')} cores, Python {escape(str(env.get('python')))}, "
                     f"{escape(str(env.get('platform')))}; git <code>"
                     f"{escape(str(git.get('commit') or 'n/a'))}</code>"
                     f"{' (dirty)' if git.get('dirty') else ''}<br>"
                     f"<span class=muted>{escape(versions)}</span></p>")
    when = sorted(r.get("finished", "") for r in records if r.get("finished"))
    if when:
        parts.append(f"<p class=muted>Runs finished {escape(when[0])} to {escape(when[-1])}.</p>")
    return "".join(parts)


def write_html(folder, records: list[dict], problems: list[str], out_dir=None) -> Path:
    """Write ``index.html`` for the runs under ``folder`` into ``out_dir`` (default: folder)."""
    import pandas as pd

    from .records import atomic_write_text
    from .report import (_column_labels, _sort_key, _spec, _task_metric_names, format_value,
                         metric_specs, row_label, table1)

    folder = Path(folder)
    out_dir = Path(out_dir) if out_dir else folder
    recs = sorted(records, key=lambda r: (str(r["task"].get("id")), _sort_key(r)))
    n_failed = sum(r["status"] == "failed" for r in recs)
    body = [f"<h1>{escape(folder.name)}: {len(recs)} runs"
            + (f", <span class=failed>{n_failed} failed</span>" if n_failed else "") + "</h1>",
            "<p class=muted>Generated by <code>lfdbench report</code> from the run records. "
            "Click a column header to sort.</p>",
            "<h2>Provenance</h2>", _provenance(folder, recs)]
    if problems:
        body.append("<p class=failed>Corrupt records skipped:</p><ul>"
                    + "".join(f"<li>{escape(p)}</li>" for p in problems) + "</ul>")

    # every run, one row each (the sortable overview)
    specs = metric_specs(recs)
    metrics = _task_metric_names(recs)
    headline = [m for m, sp in specs.items() if sp.get("headline")] or metrics[:6]
    labels = _column_labels(recs, id_fallback=False)
    rows, classes, numbers = [], [], []
    for rec, label in zip(recs, labels):
        link = _Raw(f'<a href="{escape(_rel(Path(rec["_path"]) / "run.json", out_dir))}">'
                    f"{escape(label)}</a>")
        status = rec["status"] if rec["status"] == "ok" else \
            f"{rec['status']}: {rec.get('failure_kind')}"
        row = {"run": link, "task": rec["task"].get("id") or rec["task"].get("name"),
               "status": status}
        nums = [None, None]
        for m in headline:
            v = (rec.get("metrics") or {}).get(m)
            row[row_label(m, _spec(specs, m))] = format_value(m, v, _spec(specs, m))
            nums.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                        else None)
        row["reason"] = rec.get("error") or "" if rec["status"] != "ok" else ""
        nums.append(None)
        rows.append(row)
        classes.append(rec["status"] if rec["status"] != "ok" else "")
        numbers.append(nums)
    runs = pd.DataFrame(rows).set_index("run")
    runs.index.name = "run"
    body += ["<h2>Runs</h2>", _table(runs, row_classes=classes, numbers=numbers,
                                            text_columns=("reason",))]

    by_task: dict[str, list[dict]] = {}
    for rec in recs:
        by_task.setdefault(rec["task"].get("id") or rec["task"].get("name"), []).append(rec)
    for task_id, trecs in sorted(by_task.items()):
        formatted, _ = table1(trecs, _task_metric_names(trecs))
        body += [f"<h2>Table 1 layout: {escape(task_id)}</h2>", _table(formatted)]

    cards = []
    for rec, label in zip(recs, labels):
        pngs = sorted(Path(rec["_path"]).glob("*.png")) + \
            sorted(Path(rec["_path"]).glob("figures-*/*.png"))
        failed = rec["status"] != "ok"
        imgs = "".join(f'<a href="{escape(_rel(p, out_dir))}"><img src="{escape(_rel(p, out_dir))}" '
                       f'alt="{escape(p.stem)}" loading="lazy"></a>' for p in pngs)
        why = (f"<br><span class=failed>{escape(rec['status'])}</span> "
               f"{escape(str(rec.get('error') or ''))[:300]}" if failed else "")
        task = rec["task"].get("id") or rec["task"].get("name")
        cards.append(f'<div class="run{" failed" if failed else ""}"><b>{escape(label)}</b> '
                     f"<span class=muted>{escape(str(task))}</span>{why}<br>{imgs}</div>")
    body += ["<h2>Figures of each run</h2>", f'<div class="runs">{"".join(cards)}</div>']
    page = ("<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
            f"<title>lfdbench: {escape(folder.name)}</title><style>{CSS}</style></head><body>"
            + "\n".join(body) + f"<script>{JS}</script></body></html>\n")
    return atomic_write_text(out_dir / "index.html", page)


def write_results_index(results_dir) -> Path:
    """``results/index.html``: a link to every sub-folder's page, with its run counts."""
    from .records import atomic_write_text
    from .report import collect_records

    results_dir = Path(results_dir)
    items = []
    for sub in sorted(p for p in results_dir.iterdir() if p.is_dir()):
        if not (sub / "index.html").is_file():
            continue
        recs, _ = collect_records(sub)
        n_failed = sum(r["status"] == "failed" for r in recs)
        items.append(f'<tr><td><a href="{escape(sub.name)}/index.html">{escape(sub.name)}</a></td>'
                     f"<td data-v={len(recs)}>{len(recs)}</td>"
                     f'<td data-v={n_failed}>{n_failed}</td></tr>')
    page = ("<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>lfdbench results"
            f"</title><style>{CSS}</style></head><body><h1>lfdbench results</h1>"
            "<p class=muted>Generated by <code>lfdbench index</code>. One page per folder, made "
            "by <code>lfdbench report</code> from its run records.</p>"
            '<table class="sortable"><thead><tr><th>folder</th><th>runs</th><th>failed</th></tr>'
            f"</thead><tbody>{''.join(items)}</tbody></table><script>{JS}</script></body></html>\n")
    return atomic_write_text(results_dir / "index.html", page)
