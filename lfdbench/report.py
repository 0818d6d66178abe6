"""Tables from run records.

``write_report(folder)`` reads every ``run.json`` below ``folder`` and writes

- ``runs.csv``: one row per run (an observation), its settings, status and
  every metric as columns;
- ``table1_<task>.md`` / ``.tex`` / ``.csv`` per task id: the seed paper's
  Table 1 layout, metrics as rows and methods as columns, with a published
  reference table beside ours where the task declares one.

Everything printed comes from the records: the methods' display names and
column order, the tasks' metric units, scales and directions, and the
reference tables are what the plugins described about themselves when the run
was made (``method.display_name``, ``task.metrics``, ``task.reference``). The
report names no plugin. Failed and skipped runs stay in every table, marked
with their reason. A corrupt record is listed, never silently dropped.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pandas as pd

from .citations import references_section
from .errors import LfdBenchError
from .records import CorruptRecordError, atomic_write_text, check_artefacts, read_run_record
from .runner import SEED_PARAMS


def collect_records(folder) -> tuple[list[dict], list[str]]:
    """All complete run records under ``folder`` and the problems found."""
    records, problems = [], []
    for path in sorted(Path(folder).rglob("run.json")):
        try:
            rec = read_run_record(path)
        except CorruptRecordError as exc:
            problems.append(str(exc))
            continue
        # a listed file that is there but changed; absent ones (not published) are no fault
        unfinished = check_artefacts(path.parent, rec, missing_ok=True)
        if unfinished:
            problems.append(f"{path}: unfinished job ({unfinished}); a rerun redoes it")
            continue
        rec["_path"] = str(path.parent)
        sweep = path.parent.parent.relative_to(Path(folder)).as_posix()
        rec["_sweep"] = "" if sweep == "." else sweep
        records.append(rec)
    return records, problems


# -- what the plugins said about themselves -------------------------------------------------
def method_label(rec: dict) -> str:
    return rec["method"].get("display_name") or str(rec["method"].get("name"))


def metric_specs(recs: list[dict]) -> dict[str, dict]:
    """Metric name -> its recorded spec (unit, scale, direction, display, headline, digits)."""
    specs: dict[str, dict] = {}
    for rec in recs:
        for spec in (rec.get("task") or {}).get("metrics") or []:
            if isinstance(spec, dict) and spec.get("name") and spec["name"] not in specs:
                specs[spec["name"]] = spec
    return specs


def _spec(specs: dict, metric: str) -> dict:
    return specs.get(metric) or {"name": metric}


def _scale(spec: dict) -> float:
    try:
        scale = float(spec.get("scale") or 1.0)
    except (TypeError, ValueError):
        return 1.0
    return scale if scale > 0 and math.isfinite(scale) else 1.0


def row_label(metric: str, spec: dict) -> str:
    """``"GridDTWD (×1e4 mm)"``, ``"DurationToGoal (s)"``: the metric with its display units."""
    scale = _scale(spec)
    unit = spec.get("unit") or ""
    power = math.log10(scale)
    scale_text = f"×1e{int(round(power))}" if abs(power - round(power)) < 1e-12 else f"×{scale:g}"
    parts = ([scale_text] if scale != 1.0 else []) + ([unit] if unit else [])
    name = spec.get("display") or metric
    return name + (f" ({' '.join(parts)})" if parts else "")


def protocol_versions(recs: list[dict]) -> set[str]:
    """The protocol versions the runs' task recorded (``task.protocol.protocol``)."""
    out = set()
    for rec in recs:
        proto = (rec.get("task") or {}).get("protocol")
        if isinstance(proto, dict) and proto.get("protocol"):
            out.add(str(proto["protocol"]))
    return out


def reference_of(recs: list[dict]) -> dict | None:
    """The published reference table the runs' task declared, if any."""
    for rec in recs:
        ref = (rec.get("task") or {}).get("reference")
        if isinstance(ref, dict) and isinstance(ref.get("columns"), dict):
            return ref
    return None


def runs_table(records: list[dict]) -> pd.DataFrame:
    rows = []
    for rec in records:
        row = {
            "job_id": rec["job_id"], "method": rec["method"].get("name"),
            "task_id": rec["task"].get("id") or rec["task"].get("name"),
            "status": rec["status"], "failure_kind": rec.get("failure_kind"),
            "error": rec.get("error"), "seed": rec.get("seed"),
            "certificate_verified": _certificate_flag(rec),
            "method_params": _params_str(rec["method"].get("params")),
            "task_params": _params_str(rec["task"].get("params")),
        }
        for k, v in (rec.get("metrics") or {}).items():
            row[k] = v
        rows.append(row)
    return pd.DataFrame(rows)


def _params_str(params) -> str:
    return ";".join(f"{k}={v}" for k, v in sorted((params or {}).items()))


def _certificate_flag(rec) -> str:
    cert = rec.get("certificate")
    if not cert:
        return "n/a"
    values = list(cert.values())
    if all(v is True for v in values):
        return "yes"
    if any(v is False for v in values):
        return "no"
    return "n/a"


def format_value(metric: str, value, spec: dict | None = None) -> str:
    """A metric's table cell: divided by its scale, with its declared digits.

    Counts (integers) and strings ("7/7") print as they are; above 1000 three
    significant digits.
    """
    spec = spec or {}
    if value is None:
        return "—"
    if isinstance(value, str):
        if value in ("inf", "-inf"):
            return "∞"
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(value)  # counts
    v = float(value) / _scale(spec)
    if math.isnan(v):
        return "—"
    if math.isinf(v):
        return "∞"
    digits = str(spec.get("digits") or ".2f")
    if digits.endswith("f") and abs(v) >= 1000:
        return f"{v:.3g}"
    try:
        return format(v, digits)
    except ValueError:
        return f"{v:.2f}"


def _settings(rec: dict) -> dict:
    """What may tell two runs of one method apart, flattened: method parameters, seed, the
    integrator and the task's parameters (``task.X``; a table holds one task id)."""
    out = dict(sorted((rec["method"].get("params") or {}).items()))
    out["seed"] = rec.get("seed")
    # the integrator as configured (every record has it, also one the parent wrote for a
    # timed-out or crashed job; the resolved settings in ``rec["integrator"]`` do not)
    for k, v in ((rec.get("config") or {}).get("integrator") or {}).items():
        out[f"integrator.{k}"] = v
    for k, v in ((rec.get("task") or {}).get("params") or {}).items():
        out[f"task.{k}"] = v
    return out


def _column_labels(recs: list[dict], id_fallback: bool = True, ignore: tuple = (),
                   number: bool | None = None) -> list[str]:
    """Method display name, plus the sweep and the settings that differ between its runs.

    The sweep (the sub-folder a run came from, when the report merges several) comes
    first, then the method parameters, seed, integrator and task settings that differ.
    Runs of one method with the same settings (e.g. one per LASA shape) share a label
    unless ``id_fallback`` (one table, one task), which then numbers them; never a hash.
    ``ignore``: settings left out of the label (:data:`SEED_KEYS` to pool seeds);
    ``number``: whether runs with one label are numbered (default ``id_fallback``).
    """
    number = id_fallback if number is None else number
    labels = []
    by_method: dict[str, list[dict]] = {}
    for rec in recs:
        by_method.setdefault(rec["method"]["name"], []).append(rec)
    for rec in recs:
        label = method_label(rec)
        group = by_method[rec["method"]["name"]]
        if len(group) > 1:
            settings = [_settings(r) for r in group]
            mine = _settings(rec)
            keys = list(dict.fromkeys(k for st in settings for k in st))
            differ = [k for k in keys if len({repr(st.get(k)) for st in settings}) > 1
                      and k not in ignore]
            if not id_fallback:  # one label per method and settings across variants
                differ = [k for k in differ if not k.startswith("task.")]
            parts = [f"{k}={mine.get(k)}" for k in differ]
            if len({r.get("_sweep") or "" for r in group}) > 1 and rec.get("_sweep"):
                parts.insert(0, str(rec["_sweep"]))
            if not parts and number:
                parts = [f"run {group.index(rec) + 1}"]
            if parts:
                label = f"{label} ({', '.join(parts)})"
        labels.append(label)
    return labels


#: settings that are a run's seed: the job's, and the method parameter the runner fills from it
SEED_KEYS = tuple(dict.fromkeys(("seed", *SEED_PARAMS)))


def _seed_of(rec: dict):
    return rec.get("seed")


def seed_labels(recs: list[dict], id_fallback: bool = True) -> list[str]:
    """Column labels in which runs that differ only by their seed share one label.

    Runs of one method, sweep and task id whose settings are equal but for
    :data:`SEED_KEYS`, with distinct seeds, are one seed group; every run whose label
    without its seed names such a group gets that label with the number of seeds,
    ``"LPV-DS (3 seeds)"``, so that a table shows their mean and spread, never one seed
    as the result. Every other run keeps its :func:`_column_labels` label (so a folder
    with one seed per setting is labelled exactly as before).
    """
    base = _column_labels(recs, id_fallback)
    seedless = _column_labels(recs, id_fallback, ignore=SEED_KEYS, number=False)
    groups: dict[tuple, list[int]] = {}
    for i, rec in enumerate(recs):
        rest = {k: v for k, v in _settings(rec).items() if k not in SEED_KEYS}
        key = (seedless[i], rec["task"].get("id") or rec["task"].get("name"), repr(rest))
        groups.setdefault(key, []).append(i)
    seeded: dict[str, set] = {}
    clean = set()  # runs in a group whose seeds are all distinct
    for key, idx in groups.items():
        seeds = [repr(_seed_of(recs[i])) for i in idx]
        if len(set(seeds)) == len(seeds):
            clean.update(idx)
            if len(idx) > 1:
                seeded.setdefault(key[0], set())
    for i in clean:
        if seedless[i] in seeded:
            seeded[seedless[i]].add(repr(_seed_of(recs[i])))
    def pooled(label: str) -> str:
        n = f"{len(seeded[label])} seeds"
        return f"{label[:-1]}; {n})" if label.endswith(")") else f"{label} ({n})"

    return [pooled(seedless[i]) if i in clean and seedless[i] in seeded else base[i]
            for i in range(len(recs))]


def _seed_cell(metric: str, values: list, spec: dict) -> tuple[str, object]:
    """One table cell for the runs of a seed group: ``mean ± std`` over the seeds that gave a
    finite value (``k/n`` counts summed), with how many did not; and the raw value (the mean)."""
    if values and all(isinstance(v, str) and "/" in v for v in values if v is not None) \
            and any(v is not None for v in values):
        num = den = 0
        for v in values:
            if v is None:
                continue
            a, _, b = v.partition("/")
            try:
                num, den = num + int(a), den + int(b)
            except ValueError:
                return "—", None
        text = f"{num}/{den}"
        missing = sum(v is None for v in values)
        return (text + (f" [{missing} n/a]" if missing else "")), text
    nums = [_as_number(metric, v) for v in values]
    finite = [x for x in nums if x is not None and math.isfinite(x)]
    if not finite:
        return ("∞" if any(x is not None and math.isinf(x) for x in nums) else "—"), None
    mean, std = float(np.mean(finite)), float(np.std(finite))
    text = f"{format_value(metric, mean, spec)} ± {format_value(metric, std, spec)}"
    if len(finite) < len(values):
        text += f" [{len(values) - len(finite)} n/a]"
    return text, mean


def _seed_group_cell(metric: str, group: list[dict], spec: dict) -> str:
    """A variant table's cell for a seed group: mean ± std over the seeds that ran, and how
    many failed (or their status, when none ran)."""
    ok = [r for r in group if r["status"] == "ok"]
    if not ok:
        return "/".join(sorted({r["status"] for r in group})) + f" ({len(group)} seeds)"
    text, _ = _seed_cell(metric, [(r.get("metrics") or {}).get(metric) for r in ok], spec)
    n_bad = len(group) - len(ok)
    return text + (f" [{n_bad} of {len(group)} seeds failed]" if n_bad else "")


def _seed_status(group: list[dict]) -> str:
    n_ok = sum(r["status"] == "ok" for r in group)
    if n_ok == len(group):
        return f"ok ({n_ok} seeds)"
    kinds = sorted({f"{r['status']}: {r.get('failure_kind')}" for r in group if r["status"] != "ok"})
    return f"{n_ok}/{len(group)} seeds ok; {'; '.join(kinds)}"


def _seed_certificate(group: list[dict]) -> str:
    flags = [_certificate_flag(r) for r in group]
    if len(set(flags)) == 1:
        return flags[0]
    return f"{flags.count('yes')}/{len(flags)} yes"


def _order(rec) -> float:
    order = rec["method"].get("order")
    return float(order) if isinstance(order, (int, float)) and not isinstance(order, bool) \
        else math.inf


def _sort_key(rec):
    name = str(rec["method"]["name"])
    return (_order(rec), name, _params_str(rec["method"].get("params")), rec.get("seed") or 0)


def _matches(params: dict, settings: dict) -> bool:
    """The run's parameters include every published setting (numbers compared as numbers)."""
    for key, want in (settings or {}).items():
        have = (params or {}).get(key)
        if isinstance(want, (int, float)) and isinstance(have, (int, float)) \
                and not isinstance(want, bool) and not isinstance(have, bool):
            if float(want) != float(have):
                return False
        elif have != want:
            return False
    return True


def table1(records: list[dict], metric_names: list[str] | None = None,
           with_reference: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The Table 1 layout for one task's runs.

    Where the task declared a reference table (recorded with the runs), its
    column for a method stands beside the run of that method whose parameters
    are the published settings (the first such run), with the difference; a
    published method with no such run gets its column at the end.

    Returns
    -------
    formatted : DataFrame of str
        Metrics (and Status, Certificate) as rows, methods as columns.
    raw : DataFrame
        The same cells as numbers or strings, unformatted (recorded units).
    """
    recs = sorted(records, key=_sort_key)
    specs = metric_specs(recs)
    if metric_names is None:
        metric_names = _task_metric_names(recs)
    ref = reference_of(recs) if with_reference else None
    ref_cols = (ref or {}).get("columns") or {}
    ref_settings = (ref or {}).get("settings") or {}
    ref_label = (ref or {}).get("label") or "paper"
    labels = seed_labels(recs)
    columns: dict[str, list[dict]] = {}
    for label, rec in zip(labels, recs):
        columns.setdefault(label, []).append(rec)
    formatted, raw = {}, {}
    rows = list(metric_names) + ["Status", "CertificateVerified"]
    placed = set()

    def ref_column(name):
        col = ref_cols[name] or {}
        return [str(col.get(m, "") or "—") for m in metric_names] + [ref_label, ""]

    for label, group in columns.items():
        rec = group[0]
        fcol, rcol, ours = [], [], []
        if len(group) == 1:
            failed = rec["status"] != "ok"
            for m in metric_names:
                value = (rec.get("metrics") or {}).get(m)
                rcol.append(value)
                ours.append(value)
                fcol.append(f"{rec['status']}" if failed and value is None
                            else format_value(m, value, _spec(specs, m)))
            status = rec["status"] if not failed else f"{rec['status']}: {rec.get('failure_kind')}"
            cert = _certificate_flag(rec)
        else:  # a seed group: mean and spread over its seeds
            for m in metric_names:
                values = [(r.get("metrics") or {}).get(m) for r in group]
                text, value = _seed_cell(m, values, _spec(specs, m))
                fcol.append(text)
                rcol.append(value)
                nums = [_as_number(m, v) for v in values]
                nums = [x for x in nums if x is not None and math.isfinite(x)]
                ours.append(float(np.mean(nums)) if nums else None)
            status, cert = _seed_status(group), _seed_certificate(group)
        fcol += [status, cert]
        rcol += [status, cert]
        formatted[label], raw[label] = fcol, rcol
        name = rec["method"]["name"]
        if name in ref_cols and name not in placed and \
                _matches(rec["method"].get("params"), ref_settings.get(name) or {}):
            placed.add(name)
            head = f"{method_label(rec)} ({ref_label})"
            formatted[head] = raw[head] = ref_column(name)
            diffs = [relative_difference(m, v, (ref_cols[name] or {}).get(m, ""), _spec(specs, m))
                     for m, v in zip(metric_names, ours)]
            formatted[f"{method_label(rec)} Δ"] = [_format_diff(d) for d in diffs] + ["", ""]
            raw[f"{method_label(rec)} Δ"] = diffs + [None, None]
    display = {**((ref or {}).get("names") or {}),
               **{r["method"]["name"]: method_label(r) for r in recs}}
    for name in ref_cols:  # published methods without a run at the published settings
        if name not in placed:
            head = f"{display.get(name, name)} ({ref_label})"
            formatted[head] = raw[head] = ref_column(name)
    index = [row_label(m, _spec(specs, m)) for m in metric_names] + ["Status", "CertificateVerified"]
    return (pd.DataFrame(formatted, index=index).rename_axis("metric"),
            pd.DataFrame(raw, index=rows).rename_axis("metric"))


def _as_number(metric: str, value) -> float | None:
    """A cell as a number (counts "k/n" -> k)."""
    if value is None or value == "" or value == "—":
        return None
    if isinstance(value, str):
        if "/" in value:
            try:
                return float(value.split("/")[0])
            except ValueError:
                return None
        if value in ("inf", "-inf"):
            return math.inf
        try:
            return float(value)
        except ValueError:
            return None
    return float(value)


def relative_difference(metric: str, ours, published, spec: dict | None = None) -> float | None:
    """(ours - published) / |published| in percent, ours divided by the metric's scale
    (published cells are in display units)."""
    a = _as_number(metric, ours)
    b = _as_number(metric, published)
    if a is None or b is None:
        return None
    if not isinstance(ours, str):
        a = a / _scale(spec or {})
    if b == 0:
        return 0.0 if a == 0 else math.inf
    return 100.0 * (a - b) / abs(b)


def _format_diff(d: float | None) -> str:
    if d is None:
        return ""
    if math.isinf(d):
        return "∞"
    return f"{d:+.0f}%"


def large_differences(raw: pd.DataFrame, threshold: float = 25.0) -> list[tuple[str, str, float]]:
    """(method display name, metric, difference %) for every |difference| above threshold."""
    out = []
    for col in raw.columns:
        if not col.endswith(" Δ"):
            continue
        for metric, d in raw[col].items():
            if d is not None and not (isinstance(d, float) and math.isnan(d)) and abs(d) > threshold:
                out.append((col[:-2], metric, float(d)))
    return out


def to_markdown(df: pd.DataFrame) -> str:
    head = [df.index.name or ""] + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":---:"] * len(df.columns)) + "|"]
    for idx, row in df.iterrows():
        cells = [str(idx)] + [str(v).replace("|", "\\|") for v in row.tolist()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_latex(df: pd.DataFrame, caption: str) -> str:
    def esc(s):
        s = str(s)
        for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"),
                     ("#", r"\#"), ("×", r"$\times$"), ("∞", r"$\infty$"), ("—", "--")):
            s = s.replace(a, b)
        return s
    cols = "l" + "c" * len(df.columns)
    out = [r"\begin{table}[h]", r"\centering\footnotesize", rf"\begin{{tabular}}{{{cols}}}",
           r"\toprule", " & ".join([esc(df.index.name or "")] + [esc(c) for c in df.columns]) + r" \\",
           r"\midrule"]
    for idx, row in df.iterrows():
        out.append(" & ".join([esc(idx)] + [esc(v) for v in row.tolist()]) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{esc(caption)}}}", r"\end{table}"]
    return "\n".join(out) + "\n"


def _csv_text(df: pd.DataFrame) -> str:
    buf = io.StringIO()
    df.to_csv(buf, quoting=csv.QUOTE_MINIMAL, lineterminator="\n")
    return buf.getvalue()


def write_report(folder, out_dir=None, html: bool = True, plot: tuple = ()) -> list[Path]:
    """Write ``runs.csv``, one Table 1 page per task id and (``html``) ``index.html``;
    return the paths. Raises :class:`ConfigError` when ``folder`` holds no run record.

    ``plot``: metrics to draw per variant and method in a family summary besides those the
    task marks (``MetricSpec.plot``), e.g. ``("SweptErrorArea",)``."""
    folder = Path(folder)
    out_dir = Path(out_dir) if out_dir else folder
    records, problems = collect_records(folder)
    if not records:
        from .errors import ConfigError

        raise ConfigError(f"no run records under {folder}"
                          + (f" ({len(problems)} corrupt)" if problems else "")
                          + "; nothing to report")
    known = {name for rec in records for name in (rec.get("metrics") or {})}
    unknown = [m for m in plot if m not in known]
    if unknown:
        from .errors import ConfigError

        raise ConfigError(f"cannot plot {', '.join(unknown)}: no run record under {folder} has "
                          f"such a metric (they have: {', '.join(sorted(known))})")
    written = []
    runs = runs_table(records)
    written.append(atomic_write_text(out_dir / "runs.csv", _csv_text(runs) if len(runs) else ""))
    by_task: dict[str, list[dict]] = {}
    for rec in records:
        by_task.setdefault(rec["task"].get("id") or rec["task"].get("name"), []).append(rec)
    for task_id, recs in sorted(by_task.items()):
        slug = task_id.replace("/", "_")
        metric_names = _task_metric_names(recs)
        formatted, raw = table1(recs, metric_names)
        n_failed = sum(r["status"] == "failed" for r in recs)
        note = next((r["task"].get("table_note") for r in recs if r["task"].get("table_note")), "")
        versions = protocol_versions(recs)
        if len(versions) > 1:
            raise LfdBenchError(f"the runs of {task_id} under {folder} were made under different "
                                f"protocol versions ({', '.join(sorted(versions))}); report them "
                                "from separate folders")
        if versions:
            note = f"Protocol: {next(iter(versions))}. " + note
        ref = reference_of(recs)
        header = (f"# Table 1 layout: {task_id}\n\n"
                  f"Generated by `lfdbench report` from {len(recs)} run record(s) under "
                  f"`{folder.name}/` ({n_failed} failed). Do not edit by hand.\n"
                  + (f"{note} " if note else "")
                  + "Each row's units are in its label (×k: the cell is the value divided by k). "
                  + (f"Published numbers: {ref['source']}. " if ref else "")
                  + "A cell saying `failed` belongs to a run that failed; its reason is in the "
                  "Status row and in `runs.csv`.\n\n")
        if problems:
            header += "Corrupt records skipped:\n" + "".join(f"- {p}\n" for p in problems) + "\n"
        notes = _notes(recs) + _explanations(raw, folder / "explanations.yaml", recs)
        written.append(atomic_write_text(out_dir / f"table1_{slug}.md",
                                         header + to_markdown(formatted) + notes
                                         + references_section(recs)))
        written.append(atomic_write_text(out_dir / f"table1_{slug}.tex",
                                         to_latex(formatted, f"{task_id}: lfdbench reproduction")))
        written.append(atomic_write_text(out_dir / f"table1_{slug}.csv", _csv_text(raw)))
    by_family: dict[str, list[dict]] = {}
    for rec in records:
        by_family.setdefault(rec["task"].get("name"), []).append(rec)
    for family, recs in sorted(by_family.items()):
        variants = {r["task"].get("id") for r in recs}
        if len(variants) > 1:
            written += write_family_summary(family, recs, out_dir, plot=plot)
            written.append(write_variant_tables(family, recs, out_dir, folder))
    if html:
        from .html import write_html

        written.append(write_html(folder, records, problems, out_dir))
    return written


def write_variant_tables(family: str, recs: list[dict], out_dir: Path, folder: Path) -> Path:
    """``variants_<family>.md``: each headline metric as a variant-by-method table (e.g. the
    successes per pick-and-place condition and method, or an error per LASA shape), and links
    to each run's figures in ``folder`` (relative to it, where the page normally sits)."""
    specs = metric_specs(recs)
    headline = [m for m, sp in specs.items() if sp.get("headline")] or _task_metric_names(recs)[:4]
    labels = seed_labels(recs, id_fallback=False)
    methods = list(dict.fromkeys(labels[i] for i in sorted(range(len(recs)),
                                                          key=lambda i: _sort_key(recs[i]))))
    cells: dict[tuple[str, str], list[dict]] = {}  # (variant, label) -> its runs (seeds)
    for rec, label in zip(recs, labels):
        cells.setdefault((rec["task"].get("id").split("/")[-1], label), []).append(rec)
    variants = sorted({r["task"].get("id") for r in recs})
    parts = [f"# {family}: headline metrics per variant and method\n\n"
             f"Generated by `lfdbench report` from {len(recs)} run records. Do not edit by hand. "
             "`failed` / `skipped`: the run's status (reason in `runs.csv`); a blank cell: no run.\n"]
    for metric in headline:
        grid = pd.DataFrame("", index=[v.split("/")[-1] for v in variants], columns=methods)
        for (row, label), group in cells.items():
            rec = group[0]
            if len(group) > 1:
                grid.loc[row, label] = _seed_group_cell(metric, group, _spec(specs, metric))
            elif rec["status"] != "ok":
                grid.loc[row, label] = rec["status"]
            else:
                grid.loc[row, label] = format_value(metric, (rec.get("metrics") or {}).get(metric),
                                                    _spec(specs, metric))
        grid.index.name = "variant"
        parts.append(f"\n## {row_label(metric, _spec(specs, metric))}\n\n" + to_markdown(grid))
    figures = pd.DataFrame("", index=[v.split("/")[-1] for v in variants], columns=methods)
    for (row, label), group in cells.items():
        links = []
        for rec in group:  # a seed group links every seed's figures, each named by its seed
            tag = f" seed {_seed_of(rec)}" if len(group) > 1 else ""
            links += [f"[{png.stem}{tag}]({rec['job_id']}/{png.name})"
                      for png in sorted((folder / rec["job_id"]).glob("*.png"))]
        figures.loc[row, label] = " · ".join(links)
    if (figures != "").any().any():
        figures.index.name = "variant"
        parts.append("\n## Figures of each run\n\n" + to_markdown(figures))
    return atomic_write_text(out_dir / f"variants_{family}.md", "".join(parts))


def family_table(recs: list[dict]) -> pd.DataFrame:
    """One row per run: method label, variant (task id), status and metrics as numbers."""
    rows = []
    for rec, label in zip(recs, seed_labels(recs, id_fallback=False)):
        row = {"method": label, "task_id": rec["task"].get("id"), "status": rec["status"],
               "seed": repr(_seed_of(rec))}
        for k, v in (rec.get("metrics") or {}).items():
            row[k] = _as_number(k, v)
        rows.append(row)
    return pd.DataFrame(rows)


def write_family_summary(family: str, recs: list[dict], out_dir: Path,
                         plot: tuple = ()) -> list[Path]:
    """Across the variants of one task (e.g. the 30 LASA shapes): per method and metric the
    mean and spread, the mean rank, and the failure counts; plus a bar figure per variant of
    each metric the task marks ``plot``."""
    df = family_table(recs)
    specs = metric_specs(recs)
    metric_names = [m for m in _task_metric_names(recs) if m in df.columns]
    # ranks need a direction; a metric without one ("none", or no spec) ranks lower-first
    lower = {m for m in metric_names if _spec(specs, m).get("direction", "lower") != "higher"}
    # ranks per variant and metric (1 = best); failed runs rank last
    ranks = {}
    for m in metric_names:
        col = df[m].astype(float)
        filled = col.where(df.status == "ok")
        worst = np.inf if m in lower else -np.inf
        filled = filled.fillna(worst).replace({np.nan: worst})
        # one value per variant and method: the mean over its seeds (a failed seed makes it
        # the worst), ranked among the methods; every run of the method gets that rank
        per_cell = filled.groupby([df.task_id, df.method], sort=False).transform("mean")
        cell_first = ~pd.DataFrame({"t": df.task_id, "m": df.method}).duplicated()
        cell_rank = per_cell[cell_first].groupby(df.task_id[cell_first]).rank(
            ascending=m in lower, method="average")
        key = list(zip(df.task_id, df.method))
        lookup = dict(zip([k for k, f in zip(key, cell_first) if f], cell_rank))
        ranks[m] = pd.Series([lookup[k] for k in key], index=df.index)
    rank_df = pd.DataFrame(ranks)
    summary_rows, fmt_rows = [], []
    multi_seed = bool((df.groupby("method").seed.nunique() > 1).any())
    for method, g in df.groupby("method", sort=False):
        n = len(g)
        n_failed = int((g.status == "failed").sum())
        row = {"method": method, "runs": n, "failed": n_failed,
               "skipped": int((g.status == "skipped").sum())}
        frow = dict(row)
        n_seeds = g.seed.nunique()
        if multi_seed:
            row["seeds"] = int(n_seeds)
        for m in metric_names:
            runs = g[m].astype(float)
            finite = runs[np.isfinite(runs)]
            # the spread over variants is of each variant's mean over its seeds
            vals = finite.groupby(g.task_id[finite.index], sort=False).mean()
            mean, std = (float(vals.mean()), float(vals.std(ddof=0))) if len(vals) else (None, None)
            med = float(vals.median()) if len(vals) else None
            rank = float(rank_df.loc[g.index, m].mean())
            row.update({f"{m}_mean": mean, f"{m}_std": std, f"{m}_median": med,
                        f"{m}_n": int(len(vals)), f"{m}_rank": rank})
            seed_part = ""
            if n_seeds > 1 and len(finite):
                # the spread over seeds of the mean over variants
                per_seed = finite.groupby(g.seed[finite.index], sort=False).mean()
                seed_std = float(per_seed.std(ddof=0))
                row[f"{m}_seed_std"] = seed_std
                seed_part = f", ± {format_value(m, seed_std, _spec(specs, m))} over {n_seeds} seeds"
            elif multi_seed:
                row[f"{m}_seed_std"] = None
            cell = "—" if mean is None else (f"{format_value(m, mean, _spec(specs, m))} ± "
                                              f"{format_value(m, std, _spec(specs, m))}"
                                              f"{seed_part} (r {rank:.1f})")
            if len(finite) < n:
                cell += f" [{n - len(finite)} n/a]"
            frow[m] = cell
        summary_rows.append(row)
        fmt_rows.append(frow)
    rank_of = {label: _order(rec) for rec, label in zip(recs, seed_labels(recs, id_fallback=False))}
    order = sorted(range(len(fmt_rows)), key=lambda i: rank_of.get(fmt_rows[i]["method"], math.inf))
    fmt = pd.DataFrame([fmt_rows[i] for i in order]).set_index("method").T
    fmt = fmt.rename(index={m: row_label(m, _spec(specs, m)) for m in metric_names})
    fmt.index.name = "metric"
    raw = pd.DataFrame([summary_rows[i] for i in order])
    n_variants = df.task_id.nunique()
    text = (f"# {family}: summary over {n_variants} variants\n\n"
            f"Generated by `lfdbench report` from {len(recs)} run records. Do not edit by hand.\n"
            "Each cell: mean ± standard deviation over the variants where the metric is defined "
            "(in the units of its row), then `r` the mean rank of the method per variant (1 = best; "
            "a failed run ranks last; ties share the mean rank). `[k n/a]`: k runs without a "
            "finite value (failed, diverged or never reached the goal).\n"
            + ("A method run with several seeds (`k seeds` in its name): the first ± is over the "
               "variants of each variant's mean over the seeds, the second (`over k seeds`) the "
               "standard deviation over the seeds of the mean over the variants; its rank per "
               "variant is that of its mean over the seeds (a failed seed ranks it last there).\n"
               if multi_seed else "")
            + "\n")
    written = [atomic_write_text(out_dir / f"summary_{family}.md", text + to_markdown(fmt)),
               atomic_write_text(out_dir / f"summary_{family}.csv", _csv_text(raw.set_index("method")))]
    for m in metric_names:  # the metrics the task asked to see drawn per variant
        if not (_spec(specs, m).get("plot") or m in plot):
            continue
        per_variant = df.pivot_table(index="task_id", columns="method", values=m, aggfunc="mean")
        if len(per_variant):
            written.append(_bar_figure(per_variant / _scale(_spec(specs, m)),
                                       out_dir / f"{m.lower()}_{family}.png",
                                       f"{row_label(m, _spec(specs, m))} per variant and method"))
    return written


def _bar_figure(table: pd.DataFrame, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as _np

    n_var, n_meth = table.shape
    fig, ax = plt.subplots(figsize=(max(5, 0.45 * n_var * max(1, n_meth) / 2.5), 3.6))
    width = 0.8 / max(n_meth, 1)
    x = _np.arange(n_var)
    for j, method in enumerate(table.columns):
        vals = table[method].to_numpy(float)
        ax.bar(x + j * width - 0.4 + width / 2, _np.where(_np.isfinite(vals), vals, 0), width,
               label=method)
    ax.set_xticks(x)
    ax.set_xticklabels([str(v).split("/")[-1].rsplit("-v", 1)[0] for v in table.index],
                       rotation=60 if n_var > 4 else 0, ha="right" if n_var > 4 else "center",
                       fontsize=7)
    ax.set_yscale("log")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    from .figures import save_png

    return save_png(fig, path)


def _task_metric_names(recs: list[dict]) -> list[str]:
    """The task's declared metrics in its order, then any others the records hold."""
    names = list(metric_specs(recs))
    for r in recs:
        for k in (r.get("metrics") or {}):
            if k not in names:
                names.append(k)
    return names


def _notes(recs: list[dict]) -> str:
    lines = []
    for rec in sorted(recs, key=_sort_key):
        label = method_label(rec)
        if rec["status"] != "ok":
            lines.append(f"- {label} `{rec['job_id']}`: **{rec['status']}** "
                         f"({rec.get('failure_kind')}): {rec.get('error')}")
        for metric, note in (rec.get("metric_notes") or {}).items():
            lines.append(f"- {label}, {metric}: {note}")
    return ("\n## Notes\n\n" + "\n".join(lines) + "\n") if lines else ""


def machine_name(recs: list[dict]) -> str:
    """``"2-core Intel(R) Xeon(R) ..."``: the machine(s) the runs recorded."""
    names = []
    for rec in recs:
        env = rec.get("environment") or {}
        name = f"{env.get('cpu_count', '?')}-core {env.get('processor') or 'unknown CPU'}"
        if name not in names:
            names.append(name)
    return " / ".join(names) or "unknown machine"


def _explanation(texts: dict, method: str, metric: str, d: float) -> tuple[str | None, bool]:
    """The explanation of this difference and whether it is shown whatever its size.

    An entry is a text (shown for a difference over 25 %) or a mapping ``{text, when,
    always}``: ``when: lower`` / ``higher`` applies it only when ours is below / above the
    published number, ``always: true`` shows it for every difference it applies to, so a
    timing near the threshold does not make it come and go.
    """
    for key in (f"{method}/{metric}", f"*/{metric}"):
        entry = texts.get(key)
        if entry is None:
            continue
        if isinstance(entry, dict):
            when = entry.get("when")
            if (when == "lower" and not d < 0) or (when == "higher" and not d > 0):
                continue
            return (str(entry.get("text") or "").strip() or None), bool(entry.get("always"))
        return str(entry).strip(), False
    return None, False


def _explanations(raw: pd.DataFrame, path: Path, recs: list[dict] | None = None) -> str:
    """Every difference from the paper over 25 % (and every one an ``always`` entry
    explains), with its explanation from ``path``.

    ``explanations.yaml`` (hand-written, beside the generated pages) maps
    ``"<Method>/<Metric>"`` (e.g. ``"CVF-P/TrainingTime"``) or ``"*/<Metric>"`` to a
    sentence or two, or to ``{text, when, always}`` (see :func:`_explanation`); a text's
    ``{machine}`` is the machine the runs recorded. A difference over 25 % without one is
    listed as unexplained.
    """
    import yaml

    texts = {}
    if path.is_file():
        texts = yaml.safe_load(path.read_text()) or {}
    machine = machine_name(recs or [])
    lines = []
    if texts.get("_notes"):
        lines += ["", "## Protocol and settings notes", "",
                  str(texts["_notes"]).strip().replace("{machine}", machine), ""]
    shown = []
    for method, metric, d in large_differences(raw, threshold=-1.0):
        text, always = _explanation(texts, method, metric, d)
        if abs(d) > 25.0 or (always and text):
            shown.append((method, metric, d, text, always))
    if not shown:
        return "\n".join(lines) + ("\n" if lines else "")
    any_always = any(s[4] and abs(s[2]) <= 25.0 for s in shown)
    title = ("## Differences from the paper over 25% (and the explained ones whatever their size)"
             if any_always else "## Differences from the paper over 25%")
    lines += ["", title, "",
              f"Explanations from `{path.name}` (hand-written; the numbers above are generated).", ""]
    for method, metric, d, text, _ in shown:
        text = (text or "UNEXPLAINED: no explanation written yet.").replace("{machine}", machine)
        lines.append(f"- **{method}, {metric}** ({_format_diff(d)}): {text}")
    return "\n".join(lines) + "\n"


def write_index(results_dir) -> Path:
    """``results/README.md``: every experiment's pages and figures, how each was made, the
    machine and the package versions (read from the run records)."""
    results_dir = Path(results_dir)
    lines = ["# lfdbench results", "",
             "Generated by `lfdbench index results` from the run records below. Every table "
             "here is made by `lfdbench report` from run records, never by hand; the commands "
             "that made each folder are listed with it.", ""]
    machines = {}
    for sub in sorted(p for p in results_dir.iterdir() if p.is_dir()):
        records, problems = collect_records(sub)
        pages = sorted(p for p in sub.glob("*") if p.suffix in (".md", ".png", ".csv")
                       and p.name != "README.md")
        if not records and not pages:
            continue
        lines += [f"## {sub.name}", ""]
        manifest = sub / ".lfdbench_sweep.json"
        if manifest.is_file():
            import json

            latest = json.loads(manifest.read_text())
            made_by = []
            for made in latest.get("earlier", []) + [latest]:
                took = ""
                if made.get("wall_s") is not None:
                    box = made.get("machine") or {}
                    took = (f"; the sweep took {made['wall_s'] / 60:.1f} min wall with "
                            f"{made.get('workers') or 1} worker(s) on {box.get('cpu', '?')}, "
                            f"{box.get('logical_cores', '?')} cores")
                made_by.append(f"`{made.get('command')}` (last started "
                               f"{made.get('started', '?')}{took})")
            lines += ["Made by " + "; then ".join(made_by) + ".", ""]
        if records:
            n_failed = sum(r["status"] == "failed" for r in records)
            methods = sorted({r["method"]["name"] for r in records})
            tasks = sorted({r["task"].get("id") or r["task"]["name"] for r in records})
            when = sorted(r.get("finished", "") for r in records)
            lines.append(f"{len(records)} runs ({n_failed} failed), methods {', '.join(methods)}; "
                         f"{len(tasks)} task id(s); finished {when[0][:10]} to {when[-1][:10]}.")
            lines.append("")
            for r in records:
                env = r.get("environment") or {}
                key = (env.get("processor"), env.get("cpu_count"), env.get("python"))
                machines.setdefault(key, env)
        for page in pages:
            if page.suffix == ".md" or page.suffix == ".png":
                lines.append(f"- [{page.name}]({sub.name}/{page.name})")
        figs = sorted(sub.glob("*/*.png"))
        if figs:
            lines.append(f"- per-run figures: {len(figs)} PNGs in the run folders "
                         f"(e.g. [{figs[0].parent.name}/{figs[0].name}]({sub.name}/{figs[0].parent.name}/{figs[0].name}))")
        if problems:
            lines.append(f"- {len(problems)} corrupt record(s) skipped")
        lines.append("")
    lines += ["## Machines and versions", ""]
    for (proc, cpus, py), env in machines.items():
        pk = env.get("packages") or {}
        git = env.get("git") or {}
        lines.append(f"- {proc}, {cpus} cores, Python {py}, {env.get('platform')}; git "
                     f"{git.get('commit') or 'n/a'}{' (dirty)' if git.get('dirty') else ''}")
        lines.append("  - " + ", ".join(f"{k} {v}" for k, v in pk.items() if v))
    from .html import write_results_index

    write_results_index(results_dir)
    return atomic_write_text(results_dir / "README.md", "\n".join(lines) + "\n")


def format_single_run(rec: dict, job_dir) -> str:
    """A short text summary of one run for the terminal."""
    lines = [f"run record: {Path(job_dir) / 'run.json'}"]
    specs = metric_specs([rec])
    for k, v in (rec.get("metrics") or {}).items():
        lines.append(f"  {row_label(k, _spec(specs, k)):<32} {format_value(k, v, _spec(specs, k))}")
    if rec.get("certificate"):
        lines.append(f"  {'CertificateVerified':<26} {_certificate_flag(rec)}")
    return "\n".join(lines)
