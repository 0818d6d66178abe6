"""Seeds as a sweep axis in the report (issue #16): runs that differ only by their seed are one
column with the mean and spread over the seeds; a table never shows one seed as the result.

Toy records (the report reads nothing else), with values chosen so every mean, spread and
rank can be worked out by hand.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from lfdbench.report import (family_table, seed_labels, table1, write_family_summary,
                             write_variant_tables)

METRICS = [{"name": "Err", "unit": "mm", "direction": "lower", "headline": True},
           {"name": "Reached", "direction": "higher"}]


def _rec(method, shape, seed, err, status="ok", params=None, order=1, reached="7/7"):
    metrics = {} if status != "ok" else {"Err": err, "Reached": reached}
    return {
        "job_id": f"{method}__{shape}__s{seed}", "status": status, "seed": seed,
        "failure_kind": None if status == "ok" else "infeasible",
        "error": None if status == "ok" else "toy failure",
        "method": {"name": method, "display_name": method.upper(), "order": order,
                   "params": {**(params or {}), **({"seed": seed} if method == "seeded" else {})}},
        "task": {"name": "toy", "id": f"toy/{shape}-v1", "metrics": METRICS,
                 "params": {"shape": shape}},
        "config": {}, "metrics": metrics,
    }


def _sweep(errs_by_seed_shape, shapes=("A", "B")):
    """A seeded method over 3 seeds and an unseeded one (seed 0 only) on each shape."""
    recs = []
    for shape in shapes:
        for seed in (0, 1, 2):
            recs.append(_rec("seeded", shape, seed, errs_by_seed_shape[shape][seed]))
        recs.append(_rec("plain", shape, 0, 5.0, order=2))
    return recs


ERRS = {"A": [1.0, 2.0, 3.0], "B": [3.0, 4.0, 11.0]}


def test_one_seed_per_setting_keeps_the_old_labels():
    recs = [_rec("plain", "A", 0, 1.0), _rec("plain", "A", 0, 2.0, params={"k": 2})]
    assert seed_labels(recs) == ["PLAIN (k=None)", "PLAIN (k=2)"]
    # two runs of one setting (same seed) stay numbered runs, never pooled
    recs = [_rec("plain", "A", 0, 1.0), _rec("plain", "A", 0, 2.0)]
    assert seed_labels(recs) == ["PLAIN (run 1)", "PLAIN (run 2)"]


def test_runs_differing_by_seed_share_one_label_with_the_seed_count():
    recs = _sweep(ERRS)
    labels = seed_labels(recs, id_fallback=False)
    assert set(labels[:3]) == {"SEEDED (3 seeds)"} and labels[3] == "PLAIN"
    # other settings stay in the label, the seed count joins them
    recs = [_rec("seeded", "A", s, 1.0, params={"k": k}) for k in (1, 2) for s in (0, 1)]
    assert seed_labels(recs) == ["SEEDED (k=1; 2 seeds)"] * 2 + ["SEEDED (k=2; 2 seeds)"] * 2


def test_table1_shows_mean_and_spread_over_seeds_not_one_seed():
    recs = [r for r in _sweep(ERRS) if r["task"]["id"] == "toy/A-v1"]
    formatted, raw = table1(recs, ["Err", "Reached"], with_reference=False)
    assert list(formatted.columns) == ["SEEDED (3 seeds)", "PLAIN"]
    # mean 2, population std sqrt(2/3) = 0.816
    assert formatted.loc["Err (mm)", "SEEDED (3 seeds)"] == "2.00 ± 0.82"
    assert raw.loc["Err", "SEEDED (3 seeds)"] == pytest.approx(2.0)
    assert formatted.loc["Reached", "SEEDED (3 seeds)"] == "21/21"
    assert formatted.loc["Status", "SEEDED (3 seeds)"] == "ok (3 seeds)"
    assert formatted.loc["Err (mm)", "PLAIN"] == "5.00"


def test_table1_seed_group_with_a_failed_seed_says_so():
    recs = [_rec("seeded", "A", 0, 1.0), _rec("seeded", "A", 1, 3.0),
            _rec("seeded", "A", 2, None, status="failed")]
    formatted, _ = table1(recs, ["Err"], with_reference=False)
    col = formatted["SEEDED (3 seeds)"]
    assert col["Err (mm)"] == "2.00 ± 1.00 [1 n/a]"
    assert col["Status"] == "2/3 seeds ok; failed: infeasible"


def test_family_summary_gives_spread_over_shapes_and_over_seeds(tmp_path):
    recs = _sweep(ERRS)
    write_family_summary("toy", recs, tmp_path)
    csv = pd.read_csv(tmp_path / "summary_toy.csv").set_index("method")
    row = csv.loc["SEEDED (3 seeds)"]
    # per-shape means over seeds: A 2, B 6 -> mean 4, std over shapes 2
    assert row["Err_mean"] == pytest.approx(4.0) and row["Err_std"] == pytest.approx(2.0)
    # per-seed means over shapes: 2, 3, 7 -> std over seeds sqrt(14/3)
    assert row["Err_seed_std"] == pytest.approx(np.std([2.0, 3.0, 7.0]))
    assert row["seeds"] == 3 and row["runs"] == 6
    # ranks by the mean over seeds: A: 2 < 5 (rank 1), B: 6 > 5 (rank 2) -> mean 1.5
    assert row["Err_rank"] == pytest.approx(1.5)
    assert csv.loc["PLAIN", "Err_rank"] == pytest.approx(1.5)
    text = (tmp_path / "summary_toy.md").read_text()
    assert "4.00 ± 2.00, ± 2.16 over 3 seeds (r 1.5)" in text
    assert "over the seeds of the mean over the variants" in text


def test_a_failed_seed_ranks_the_method_last_on_that_shape(tmp_path):
    recs = _sweep(ERRS)
    recs[0] = _rec("seeded", "A", 0, None, status="failed")  # seed 0 on A fails
    write_family_summary("toy", recs, tmp_path)
    csv = pd.read_csv(tmp_path / "summary_toy.csv").set_index("method")
    # A: the seeded method ranks last (2) though its other seeds beat 5; B: 2 as before
    assert csv.loc["SEEDED (3 seeds)", "Err_rank"] == pytest.approx(2.0)
    assert csv.loc["SEEDED (3 seeds)", "failed"] == 1


def test_variant_table_cells_are_seed_means(tmp_path):
    recs = _sweep(ERRS)
    recs[5] = _rec("seeded", "B", 1, None, status="failed")
    path = write_variant_tables("toy", recs, tmp_path, tmp_path)
    text = path.read_text()
    assert "| A-v1 | 2.00 ± 0.82 | 5.00 |" in text
    assert "| B-v1 | 7.00 ± 4.00 [1 of 3 seeds failed] | 5.00 |" in text
    assert "seed=" not in text


def test_family_table_names_each_runs_seed():
    df = family_table(_sweep(ERRS))
    assert list(df.seed[:3]) == ["0", "1", "2"]
    assert df.method.nunique() == 2
