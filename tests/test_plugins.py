"""Discovery, the contract checks (one test per plugin and check), generated configs, and
third-party method and task packages running beside the built-ins."""

import ast
import csv
import inspect
import json
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from lfdbench import registry
from lfdbench.errors import ContractError
from lfdbench.checks import check_id, check_method, format_checks, iter_checks
from lfdbench.configs import register_plugin_configs

from conftest import REPO, run_cli

BUILTIN_METHODS = ["clfdm", "cvfp", "dmp", "lpvds", "seds", "vfp"]
BUILTIN_TASKS = ["iiwa", "lasa"]
# the optional extra lfdbench[neural] (their contract: tests/test_neural_methods.py)
NEURAL_METHODS = ["nnbc", "sdsef", "sdd"]
PLUGIN_ONLY_LIBRARIES = {"jax", "jaxlib", "optax"}


def test_builtin_plugins_are_found_by_convention():
    methods, tasks = registry.available("method"), registry.available("task")
    for kind, names, found in (("method", BUILTIN_METHODS, methods), ("task", BUILTIN_TASKS, tasks)):
        assert set(names) <= set(found)
        for name in names:
            info = found[name]
            assert info.source == "built-in" and info.error is None, info
            assert info.load().name == name
    # one package may hold a family: VF-P and CVF-P come from methods/polyfield/
    assert methods["vfp"].target.split(":")[0] == methods["cvfp"].target.split(":")[0] \
        == "lfdbench.methods.polyfield"


@pytest.mark.parametrize("name, label, check", list(iter_checks("method", BUILTIN_METHODS)),
                         ids=check_id)
def test_method_contract(name, label, check):
    check(name)


@pytest.mark.parametrize("name, label, check", list(iter_checks("task", BUILTIN_TASKS)),
                         ids=check_id)
def test_task_contract(name, label, check):
    check(name)


def test_core_names_no_plugin_and_imports_none():
    """No module under lfdbench/ imports from methods/ or tasks/ or names a built-in plugin."""
    names = BUILTIN_METHODS + BUILTIN_TASKS + ["polyfield", "gmr", "CVF-P", "VF-P", "SEDS",
                                               "CLFDM", "DMP", "LASA", "iiwa", "GridDTWD", "LPVDS", "LPV-DS"] \
        + NEURAL_METHODS + ["neural", "NN/BC", "SDS-EF", "SDD", "jax", "jaxlib", "optax"]
    offenders = []
    for path in sorted((REPO / "lfdbench").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and \
                    (node.module.startswith(("lfdbench.methods", "lfdbench.tasks"))
                     or (node.level and node.module.split(".")[0] in ("methods", "tasks"))):
                offenders.append(f"{path.name}: imports {node.module}")
            if isinstance(node, ast.Import):
                offenders += [f"{path.name}: imports {a.name}" for a in node.names
                              if a.name.startswith(("lfdbench.methods", "lfdbench.tasks"))
                              or a.name.split(".")[0] in PLUGIN_ONLY_LIBRARIES]
            if isinstance(node, ast.ImportFrom) and node.module and not node.level and \
                    node.module.split(".")[0] in PLUGIN_ONLY_LIBRARIES:
                offenders.append(f"{path.name}: imports {node.module}")
        # code, not prose: string constants and names outside docstrings
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.Module, ast.AsyncFunctionDef)):
                body = getattr(node, "body", [])
                if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                    body[0].value.value = ""  # drop the docstring
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                words = node.value.replace("/", " ").replace(",", " ").split()
                offenders += [f"{path.name}: names {w!r}" for w in words if w in names]
    assert not offenders, offenders


def test_builtin_plugins_use_only_the_public_api():
    import lfdbench

    public = set(lfdbench.__all__)
    offenders = []
    for folder in ("methods", "tasks"):
        for path in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                        and node.module.startswith("lfdbench"):
                    if node.module != "lfdbench":
                        offenders.append(f"{path.relative_to(REPO)}: from {node.module}")
                    else:
                        offenders += [f"{path.relative_to(REPO)}: {a.name}" for a in node.names
                                      if a.name not in public]
    assert not offenders, offenders


def test_third_party_plugin_via_entry_points(toy_plugin):
    methods = registry.available("method")
    assert "toy_linear" in methods and "entry point (lfdbench-toyplugin 0.3.0)" == methods["toy_linear"].source
    results = check_method("toy_linear")
    assert all(r.passed for r in results), format_checks("toy_linear", results)
    out = run_cli(["list"], cwd=REPO)
    assert out.returncode == 0
    line = next(l for l in out.stdout.splitlines() if "toy_linear" in l)
    assert "0.3.0" in line and "entry point" in line


def test_check_method_fails_a_broken_plugin(toy_plugin):
    results = {r.name: r for r in check_method("toy_faulty")}
    assert all(r.passed for r in results.values())  # mode=ok meets the contract
    out = run_cli(["check-method", "no_such_method"], cwd=REPO)
    assert out.returncode == 4 and "unknown method 'no_such_method'" in out.stdout


def test_check_task_from_the_command_line(toy_task):
    out = run_cli(["check-task", "toy_spiral"], cwd=REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "5 passed, 0 failed" in out.stdout


def _broken_distribution(folder: Path, error: str) -> Path:
    """An installed distribution whose method plugin raises when imported."""
    (folder / "lfdbench_broken.py").write_text(f"raise RuntimeError({error!r})\n")
    info = folder / "lfdbench_broken-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lfdbench-broken\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[lfdbench.methods]\nbroken = lfdbench_broken:Broken\n")
    return folder


def test_a_plugin_that_fails_to_import_is_listed_not_fatal(tmp_path, monkeypatch):
    site = _broken_distribution(tmp_path, "needs a GPU driver")
    monkeypatch.setenv("PYTHONPATH", str(site))
    out = run_cli(["list"], cwd=REPO)
    assert out.returncode == 0, out.stderr
    line = next(l for l in out.stdout.splitlines() if l.split()[1:2] == ["broken"])
    assert "cannot be loaded" in line and "RuntimeError: needs a GPU driver" in line
    assert any(l.split()[1:2] == ["cvfp"] for l in out.stdout.splitlines())
    # the others still run
    out = run_cli(["method=vfp", "task.shape=Angle", "method.degree=2", "figures=false",
                   "timeout_s=0", f"output_root={tmp_path / 'out'}"], cwd=REPO)
    assert out.returncode == 0, out.stdout + out.stderr


def test_a_plugin_missing_its_optional_extra_is_listed_unavailable_with_the_install_command(
        tmp_path):
    """Generic: the missing module is a requirement of an extra of the plugin's distribution."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "lfdbench_fancy.py").write_text("import lfdbench_toy_missing_dependency\n")
    info = site / "lfdbench_fancy-0.2.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: lfdbench-fancy\nVersion: 0.2\nProvides-Extra: gpu\n"
        "Requires-Dist: lfdbench-toy-missing-dependency>=1; extra == \"gpu\"\n")
    (info / "entry_points.txt").write_text("[lfdbench.methods]\nfancy = lfdbench_fancy:Fancy\n")
    out = run_cli(["list"], cwd=REPO, env={"PYTHONPATH": str(site)})
    assert out.returncode == 0, out.stderr
    line = next(l for l in out.stdout.splitlines() if l.split()[1:2] == ["fancy"])
    assert "unavailable" in line and "pip install 'lfdbench-fancy[gpu]'" in line, line
    # a module no extra lists stays a plain import failure
    (site / "lfdbench_fancy.py").write_text("import lfdbench_nobody_requires_this\n")
    out = run_cli(["list"], cwd=REPO, env={"PYTHONPATH": str(site)})
    line = next(l for l in out.stdout.splitlines() if l.split()[1:2] == ["fancy"])
    assert "cannot be loaded" in line and "ModuleNotFoundError" in line, line


def test_builtin_neural_plugins_without_their_extra_say_how_to_install_it(tmp_path):
    """With jax not installed, methods/neural/ is listed as unavailable, the others still load;
    with a jax that is installed but fails to import, running a neural method says the same."""
    hide = tmp_path / "no_jax"
    hide.mkdir()
    (hide / "sitecustomize.py").write_text(  # jax looks uninstalled to this process
        "import sys\n\nclass _NoJax:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'jax':\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n\n"
        "sys.meta_path.insert(0, _NoJax())\n")
    out = run_cli(["list"], cwd=REPO, env={"PYTHONPATH": str(hide)})
    assert out.returncode == 0, out.stderr
    line = next(l for l in out.stdout.splitlines() if l.split()[1:2] == ["neural"])
    assert "unavailable" in line and "pip install 'lfdbench[neural]'" in line, line
    assert any(l.split()[1:2] == ["cvfp"] for l in out.stdout.splitlines())
    broken = tmp_path / "broken_jax" / "jax"
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'jax'\", name='jax')\n")
    out = run_cli(["method=nnbc", "task.shape=Angle", "figures=false",
                   f"output_root={tmp_path / 'out'}"], cwd=REPO,
                  env={"PYTHONPATH": str(broken.parent)})
    assert out.returncode != 0
    assert "pip install 'lfdbench[neural]'" in out.stderr and "Traceback" not in out.stderr, \
        out.stderr


def test_unknown_names_and_bad_types_are_config_errors():
    from lfdbench.errors import ConfigError, UnknownPluginError

    with pytest.raises(UnknownPluginError, match="unknown method 'nope'"):
        registry.make("method", "nope")
    with pytest.raises(UnknownPluginError, match="unknown method 'cvpf'; did you mean 'cvfp'"):
        registry.make("method", "cvpf")
    with pytest.raises(UnknownPluginError, match="unknown task"):
        registry.make("task", "nope")
    with pytest.raises(UnknownPluginError, match="no parameter.*'degre'.*did you mean 'degree'"):
        registry.make("method", "cvfp", {"degre": 3})
    with pytest.raises(ConfigError, match="task.horizon_factor must be a number"):
        registry.make("task", "lasa", {"horizon_factor": "long"})
    with pytest.raises(ConfigError, match="task.train must be a non-empty list of demonstration numbers"):
        registry.make("task", "lasa", {"train": 3})


def _group_options(group):
    register_plugin_configs()
    return sorted(registry.loadable(group))


@pytest.mark.parametrize("method", BUILTIN_METHODS)
@pytest.mark.parametrize("task", BUILTIN_TASKS)
def test_every_method_task_config_composes(method, task):
    register_plugin_configs()
    with initialize_config_module("lfdbench.conf", version_base="1.3"):
        cfg = compose("config", overrides=[f"method={method}", f"task={task}"])
    assert cfg.method.name == method and cfg.task.name == task
    for kind, name in (("method", method), ("task", task)):
        params = OmegaConf.to_container(cfg[kind], resolve=True)
        params.pop("name")
        registry.make(kind, name, params)


def test_configs_are_the_constructors_defaults_and_cannot_drift():
    """Every default lives in the constructor: no method/task YAML exists to drift, and the
    composed config of every plugin equals its signature's defaults."""
    assert not list((REPO / "conf").glob("method/*.yaml"))
    assert not list((REPO / "conf").glob("task/*.yaml"))
    register_plugin_configs()
    for kind in ("method", "task"):
        for name, cls in registry.loadable(kind).items():
            with initialize_config_module("lfdbench.conf", version_base="1.3"):
                cfg = compose("config", overrides=[f"{kind}={name}"])
            node = OmegaConf.to_container(cfg[kind], resolve=True)
            assert node.pop("name") == name
            sig = inspect.signature(cls.__init__)
            expected = {k: p.default for k, p in sig.parameters.items() if k != "self"}
            expected = {k: list(v) if isinstance(v, tuple) else v for k, v in expected.items()}
            assert node == expected, (kind, name)


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (REPO / "conf" / "experiment").glob("*.yaml")))
def test_every_experiment_composes(experiment):
    register_plugin_configs()
    with initialize_config_module("lfdbench.conf", version_base="1.3"):
        cfg = compose("config", overrides=[f"+experiment={experiment}"], return_hydra_config=True)
    # a companion grid writes into its main experiment's folder (iiwa_fig6_vfp, lasa_modern_unseeded)
    assert cfg.name == experiment.removesuffix("_vfp").removesuffix("_unseeded")


def test_config_groups_mirror_the_registry(toy_plugin):
    assert set(BUILTIN_METHODS) | {"toy_linear", "toy_faulty"} <= set(_group_options("method"))
    assert set(BUILTIN_TASKS) <= set(_group_options("task"))


def _table(path: Path) -> list[list[str]]:
    return list(csv.reader(path.open()))


def test_third_party_method_and_task_sweep_beside_builtins(toy_plugin, toy_task, tmp_path):
    """A method package and a task package, each installed on its own, run in one sweep with
    built-in methods (picked by glob, which sees entry points), and the tables label them
    with their own display names and units."""
    out = run_cli(["-m", "method=glob(toy_*)", "task=toy_spiral", "figures=false", "name=globbed",
                   f"output_root={tmp_path}"], cwd=REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    assert {json.loads(p.read_text())["method"]["name"] for p in (tmp_path / "globbed").glob("*/run.json")} \
        == {"toy_linear", "toy_faulty"}
    out = run_cli(["-m", "method=toy_linear,vfp,dmp", "task=toy_spiral", "task.turn=slow,fast",
                   "figures=false", "name=mixed2", f"output_root={tmp_path}"], cwd=REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    sweep = tmp_path / "mixed2"
    records = [json.loads(p.read_text()) for p in sweep.glob("*/run.json")]
    assert len(records) == 6 and all(r["status"] == "ok" for r in records), \
        [(r["job_id"], r.get("error")) for r in records]
    md = (sweep / "table1_toy_spiral_slow-v1.md").read_text()
    header = md.splitlines()[md.splitlines().index(next(l for l in md.splitlines()
                                                         if l.startswith("| metric")))]
    assert header.split("|")[2:5] == [" DMP ", " VF-P ", " Toy linear "], header
    assert "| PathError (m) |" in md and "| Reached |" in md and "Toy task: positions in metres." in md
    assert "mm" not in md and "GridDTWD" not in md
    variants = (sweep / "variants_toy_spiral.md").read_text()
    assert "## PathError (m)" in variants and "Toy linear" in variants


@pytest.mark.parametrize("kind, method, absent, present", [
    # SEDS's and CLF-DM's compiled fields (the kernels module imports numba) come the same way
    ("method", "seds", ("sklearn", "numba", "lfdbench.methods.gmr.kernels"),
     ("sklearn.mixture", "numba", "lfdbench.methods.gmr.kernels")),
    ("method", "clfdm", ("sklearn", "numba", "lfdbench.methods.gmr.kernels"),
     ("sklearn.mixture", "numba", "lfdbench.methods.gmr.kernels")),
    # and DMP's compiled rhs
    ("method", "dmp", ("numba", "lfdbench.methods.dmp.kernels"),
     ("numba", "lfdbench.methods.dmp.kernels")),
    # and a task's: the iiwa obstacle modulation's compiled sum and bookkeeping
    ("task", "iiwa", ("numba", "lfdbench.tasks.iiwa.kernels"),
     ("numba", "lfdbench.tasks.iiwa.kernels")),
])
def test_preload_modules_stay_out_of_a_process_start_and_come_with_get_class(kind, method, absent,
                                                                          present):
    """A plugin's ``preload`` (scikit-learn for SEDS, CLF-DM and LPV-DS; SEDS's and CLF-DM's
    kernels; DMP's compiled integration; the iiwa task's kernels) is not imported by discovering every plugin (what
    ``lfdbench list`` and the configs need), and is by ``get_class``, which resolves a plugin
    for a job (a sweep worker then holds it for its forked jobs)."""
    code = ("import sys\nfrom lfdbench import registry\n"
            "registry.loadable('method'); registry.loadable('task')\n"
            f"print('at_start', *[m in sys.modules for m in {absent!r}])\n"
            f"registry.get_class({kind!r}, {method!r})\n"
            f"print('after_get_class', *[m in sys.modules for m in {present!r}])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == (["at_start"] + ["False"] * len(absent)
                                  + ["after_get_class"] + ["True"] * len(present)), out.stdout
    for name in ("seds", "clfdm", "lpvds"):
        assert "sklearn.mixture" in registry.get_class("method", name).preload


def _preloading_distribution(site: Path, preload: str) -> Path:
    """An installed distribution whose method lists ``preload`` (an extra requires it)."""
    site.mkdir(parents=True, exist_ok=True)
    (site / "lfdbench_heavy.py").write_text(
        "import numpy as np\nfrom lfdbench import Method\n\n"
        "class Heavy(Method):\n"
        f"    preload = ({preload!r},)\n"
        "    def fit(self, demos):\n        self.n_ = len(demos)\n        return self\n"
        "    def predict(self, X):\n        return -np.asarray(X, float)\n")
    info = site / "lfdbench_heavy-0.3.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: lfdbench-heavy\nVersion: 0.3\nProvides-Extra: big\n"
        "Requires-Dist: lfdbench-toy-heavy-library>=1; extra == \"big\"\n")
    (info / "entry_points.txt").write_text("[lfdbench.methods]\nheavy = lfdbench_heavy:Heavy\n")
    return site


def test_a_preload_that_is_not_installed_makes_the_plugin_unavailable(tmp_path, monkeypatch):
    site = _preloading_distribution(tmp_path / "site", "lfdbench_toy_heavy_library.core")
    out = run_cli(["list"], cwd=REPO, env={"PYTHONPATH": str(site)})
    assert out.returncode == 0, out.stderr
    line = next(l for l in out.stdout.splitlines() if l.split()[1:2] == ["heavy"])
    assert "unavailable" in line and "pip install 'lfdbench-heavy[big]'" in line, line
    assert any(l.split()[1:2] == ["cvfp"] for l in out.stdout.splitlines())
    # installed but broken: discovery (a look-up) passes, get_class (the import) names it
    (site / "lfdbench_toy_heavy_library").mkdir()
    (site / "lfdbench_toy_heavy_library" / "__init__.py").write_text("")
    (site / "lfdbench_toy_heavy_library" / "core.py").write_text(
        "raise RuntimeError('needs a GPU driver')\n")
    monkeypatch.syspath_prepend(str(site))
    registry.clear_caches()
    try:
        assert registry.available("method")["heavy"].error is None
        with pytest.raises(ContractError, match="method plugin 'heavy'.*RuntimeError: needs a "
                                                "GPU driver"):
            registry.get_class("method", "heavy")
    finally:
        sys.modules.pop("lfdbench_toy_heavy_library", None)
        sys.modules.pop("lfdbench_toy_heavy_library.core", None)
        sys.modules.pop("lfdbench_heavy", None)
        monkeypatch.undo()
        registry.clear_caches()
