"""`lfdbench report --plot`: more per-variant figures than the task draws, from the records."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from lfdbench.errors import ConfigError
from lfdbench.report import write_report

from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]


def test_report_plot_draws_a_named_metric_and_refuses_an_unknown_one(tmp_path):
    folder = tmp_path / "cvfp_tube"
    shutil.copytree(REPO / "results" / "cvfp_tube", folder)
    (folder / "swepterrorarea_lasa.png").unlink(missing_ok=True)
    written = write_report(folder, plot=("SweptErrorArea",))
    assert folder / "swepterrorarea_lasa.png" in written
    assert folder / "griddtwd_lasa.png" in written  # the task's own figure stays
    with pytest.raises(ConfigError, match="cannot plot Nope: no run record"):
        write_report(folder, plot=("Nope",))
    out = run_cli(["report", str(folder), "--plot", "Nope"], cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1
