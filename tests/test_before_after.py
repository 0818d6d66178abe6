"""scripts/before_after.py on two tiny fake result folders."""

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "before_after.py"


def _script():
    spec = importlib.util.spec_from_file_location("before_after", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write(folder: Path, name: str, method: dict, task_id: str, params: dict, seed: int,
           metrics: dict):
    rec = {"method": method, "task": {"name": "lasa", "id": task_id, "params": params},
           "seed": seed, "metrics": metrics}
    (folder / name).mkdir(parents=True)
    (folder / name / "run.json").write_text(json.dumps(rec))


def test_pairs_runs_across_task_versions_and_lists_changed_metrics(tmp_path, capsys):
    old, new = tmp_path / "old", tmp_path / "new"
    vfp = {"name": "vfp", "params": {"degree": 5}}
    angle, nshape = {"shape": "Angle"}, {"shape": "NShape"}
    _write(old, "a", vfp, "lasa/Angle-v1", angle, 0,
           {"TestVelocityError": 453.97, "NumberReachedGoal": "7/7", "GridDTWD": 2.0})
    _write(new, "a", vfp, "lasa/Angle-v2", angle, 0,
           {"TestVelocityError": 446.71, "NumberReachedGoal": "7/7", "GridDTWD": 2.0})
    _write(old, "b", vfp, "lasa/NShape-v1", nshape, 0, {"GridDTWD": 10.0, "DurationToGoal": None})
    _write(new, "b", vfp, "lasa/NShape-v2", nshape, 0, {"GridDTWD": 8.0, "DurationToGoal": 3.5})
    # different seed or method params: not paired
    _write(old, "c", vfp, "lasa/NShape-v1", nshape, 1, {"GridDTWD": 1.0})
    _write(new, "d", {"name": "vfp", "params": {"degree": 3}}, "lasa/NShape-v2", nshape, 0,
           {"GridDTWD": 1.0})
    mod = _script()
    table, counts = mod.compare(old, new)
    assert counts == {"unchanged": 2, "changed": 3, "paired runs": 2, "only in old": 1,
                      "only in new": 1}
    rows = {(r["metric"], r["run"].split(" / ")[1]): r for r in table.to_dict("records")}
    tve = rows[("TestVelocityError", "lasa/Angle-v2")]
    assert (tve["old"], tve["new"]) == (453.97, 446.71)
    assert tve["relative change"] == f"{(446.71 - 453.97) / 453.97:+.3%}"
    assert rows[("GridDTWD", "lasa/NShape-v2")]["relative change"] == "-20.000%"
    assert rows[("DurationToGoal", "lasa/NShape-v2")]["relative change"] == ""  # None -> 3.5
    assert mod.main([str(old), str(new)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("| run | metric | old | new | relative change |")
    assert "| vfp / lasa/Angle-v2 / seed 0 | TestVelocityError | 453.97 | 446.71 | -1.599% |" in out
    assert "unchanged: 2, changed: 3" in out


def test_ignore_param_pairs_runs_across_a_parameter_added_later(tmp_path, capsys):
    old, new = tmp_path / "old", tmp_path / "new"
    shape = {"shape": "Angle"}
    _write(old, "a", {"name": "cvfp", "params": {"tau": 1.0}}, "lasa/Angle-v2", shape, 0,
           {"GridDTWD": 2.0})
    _write(new, "a", {"name": "cvfp", "params": {"tau": 1.0, "tube_radius": None}},
           "lasa/Angle-v2", shape, 0, {"GridDTWD": 3.0})
    mod = _script()
    assert mod.compare(old, new)[1]["paired runs"] == 0
    table, counts = mod.compare(old, new, ignore=("tube_radius",))
    assert counts["paired runs"] == 1 and table["new"].tolist() == [3.0]
    assert mod.main([str(old), str(new), "--ignore-param", "tube_radius", "--title", "T"]) == 0
    out = capsys.readouterr().out
    assert f"before_after.py {old} {new} --ignore-param tube_radius`" in out
    assert "paired runs: 1" in out
