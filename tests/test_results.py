"""The committed result pages are exactly what `lfdbench report` makes from the stored records."""

import os
from pathlib import Path

import pytest

from lfdbench.report import write_report

from conftest import REPO

RESULT_DIRS = sorted(p.parent.parent for p in (REPO / "results").glob("*/*/run.json"))
RESULT_DIRS = sorted(set(RESULT_DIRS))


@pytest.mark.parametrize("folder", RESULT_DIRS, ids=[p.name for p in RESULT_DIRS])
def test_report_regenerates_the_committed_tables(folder: Path, tmp_path):
    written = write_report(folder, out_dir=tmp_path)
    assert written
    for new in written:
        if new.suffix == ".png":  # figures are not byte-stable across matplotlib builds
            continue
        committed = folder / new.name
        assert committed.is_file(), f"{committed} is not committed; run lfdbench report {folder}"
        text = new.read_text()
        if new.suffix == ".html":  # its links to the runs are relative to where it was written
            text = text.replace(os.path.relpath(folder, tmp_path) + "/", "")
        assert text == committed.read_text(), (
            f"{committed.relative_to(REPO)} differs from what the report makes; "
            f"run `lfdbench report {folder.relative_to(REPO)}`")


def test_table1_differences_are_all_explained():
    page = REPO / "results" / "paper_table1" / "table1_lasa_Angle-v2.md"
    text = page.read_text()
    for method in ("DMP", "SEDS", "CLFDM", "CVF-P", "VF-P"):
        assert f"| {method} |" in text or f"| {method} " in text, method
    assert "UNEXPLAINED" not in text


def test_index_lists_every_experiment_that_wrote_into_a_folder(tmp_path):
    import json

    from lfdbench.hydra_callbacks import _sweep_key
    from lfdbench.report import write_index

    assert _sweep_key("lfdbench +experiment=a force=true") == _sweep_key("lfdbench +experiment=a")
    assert _sweep_key("lfdbench +experiment=a") != _sweep_key("lfdbench +experiment=b")
    folder = tmp_path / "results" / "fig"
    folder.mkdir(parents=True)
    (folder / "summary.md").write_text("x\n")
    box = {"cpu": "CPU-X", "logical_cores": 2}
    (folder / ".lfdbench_sweep.json").write_text(json.dumps({
        "command": "lfdbench +experiment=b", "started": "t2", "wall_s": 6.0, "workers": 1,
        "machine": box, "earlier": [{"command": "lfdbench +experiment=a", "started": "t1",
                                     "wall_s": 66.0, "workers": 2, "machine": box}]}))
    text = write_index(tmp_path / "results").read_text()
    assert ("Made by `lfdbench +experiment=a` (last started t1; the sweep took 1.1 min wall with "
            "2 worker(s) on CPU-X, 2 cores); then `lfdbench +experiment=b`") in text
