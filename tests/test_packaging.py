"""The three packages install as their ecosystem expects: no import cycle between them, every
runtime dependency declared (setup.py install_requires, package.xml), the node plumbing in one
module, and `pip install src/mr_strut_model` into a fresh venv gives a working `mr-strut`."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mr_strut_model", "mr_strut_hw", "mr_strut_controller")
# what each package may import of the others (hw depends on model and controller, controller on model)
MAY_IMPORT = {"mr_strut_model": set(), "mr_strut_controller": {"mr_strut_model"},
              "mr_strut_hw": {"mr_strut_model", "mr_strut_controller"}}
# imported top-level name -> the distribution that provides it (PyPI name as install_requires has it)
DISTRIBUTION = {
    "numpy": "numpy", "scipy": "scipy", "numba": "numba", "yaml": "PyYAML", "rosbags": "rosbags", "mcap": "mcap",
    "lz4": "lz4", "backports": "backports.zstd", "matplotlib": "matplotlib", "plotly": "plotly",
    "nidaqmx": "nidaqmx", "tqdm": "tqdm", "threadpoolctl": "threadpoolctl", "distributed": "distributed",
    "rclpy": "ros-jazzy-rclpy", "rcl_interfaces": "ros-jazzy-rclpy", "rosgraph_msgs": "ros-jazzy-rclpy",
    "lifecycle_msgs": "ros-jazzy-lifecycle-msgs", "ament_index_python": "ros-jazzy-ament-index-python",
    "std_msgs": "ros-jazzy-common-interfaces", "std_srvs": "ros-jazzy-common-interfaces",
    "sensor_msgs": "ros-jazzy-common-interfaces", "diagnostic_msgs": "ros-jazzy-common-interfaces",
    "mr_strut_model": "mr_strut_model", "mr_strut_controller": "mr_strut_controller",
}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "rosgraph_msgs", "lifecycle_msgs", "ament_index_python", "std_msgs",
                "std_srvs", "sensor_msgs", "diagnostic_msgs", "mr_strut_model", "mr_strut_controller"}
STDLIB_LATER = {"compression"}  # Python 3.14's zstd (bagio imports backports.zstd before it)


def _modules(pkg: str) -> list[Path]:
    return sorted(p for p in (ROOT / "src" / pkg / pkg).rglob("*.py") if "__pycache__" not in p.parts)


def _imports(path: Path) -> set[str]:
    """Top-level names of every absolute import in a module (at any depth: lazy imports count),
    and of importlib.import_module("...") calls with a literal name."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            names.add(node.args[0].value.split(".")[0])
    return names


def _third_party(pkg: str) -> dict[str, set[str]]:
    """imported name -> modules importing it, outside the standard library and the package itself."""
    out: dict[str, set[str]] = {}
    for path in _modules(pkg):
        for name in _imports(path) - set(sys.stdlib_module_names) - STDLIB_LATER - {pkg, "__future__"}:
            out.setdefault(name, set()).add(str(path.relative_to(ROOT)))
    return out


def _setup_requirements(pkg: str) -> set[str]:
    """Distribution names in setup.py's install_requires and extras_require (literals)."""
    tree = ast.parse((ROOT / "src" / pkg / "setup.py").read_text())
    reqs: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg in ("install_requires", "extras_require"):
            for c in ast.walk(node.value):
                if isinstance(c, ast.Constant) and isinstance(c.value, str) and c is not node.value:
                    m = re.match(r"[A-Za-z0-9_.\-]+", c.value)
                    if m and not (isinstance(node.value, ast.Dict) and c in node.value.keys):
                        reqs.add(m.group(0))
    return reqs


def _exec_depends(pkg: str) -> set[str]:
    root = ET.parse(ROOT / "src" / pkg / "package.xml").getroot()
    return {e.text.strip() for e in root if e.tag in ("exec_depend", "depend") and e.text}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_no_import_of_a_package_that_depends_on_this_one(pkg):
    """mr_strut_model imports neither mr_strut_hw nor mr_strut_controller (they depend on it),
    the controller does not import mr_strut_hw: no cycle between the packages."""
    others = set(PACKAGES) - {pkg} - MAY_IMPORT[pkg]
    bad = {f"{path.relative_to(ROOT)}: {name}" for path in _modules(pkg) for name in _imports(path) & others}
    assert not bad, sorted(bad)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_runtime_dependency_is_declared(pkg):
    imported = _third_party(pkg)
    unknown = set(imported) - set(DISTRIBUTION)
    assert not unknown, f"imports with no known distribution: { {n: sorted(imported[n]) for n in unknown} }"
    declared = _setup_requirements(pkg)
    missing = {n: DISTRIBUTION[n] for n in imported if DISTRIBUTION[n] not in declared}
    assert not missing, f"{pkg}/setup.py does not declare {missing}"
    deps = _exec_depends(pkg)
    ros_missing = sorted(n for n in imported if n in ROS_PACKAGES and n not in deps)
    assert not ros_missing, f"{pkg}/package.xml does not exec_depend on {ros_missing}"
    # the Python libraries with a rosdep key are declared by it
    for name, key in (("numpy", "python3-numpy"), ("scipy", "python3-scipy"), ("yaml", "python3-yaml"),
                      ("matplotlib", "python3-matplotlib")):
        if name in imported:
            assert key in deps, f"{pkg}/package.xml: {key}"


def test_node_plumbing_lives_in_one_module():
    """QoS profiles, real-time priority, heap freezing and the frame messages are made in
    mr_strut_model/node_common.py only, and every node module imports it."""
    common = ROOT / "src/mr_strut_model/mr_strut_model/node_common.py"
    nodes = [p for pkg in PACKAGES for p in _modules(pkg) if p.name.endswith("_node.py")]
    assert len(nodes) == 5, nodes
    plumbing = re.compile(r"QoSProfile\(|sched_setscheduler|gc\.freeze\(|MultiArrayDimension\(|rclpy\.init\(args")
    for path in nodes:
        text = path.read_text()
        assert "node_common import" in text, f"{path.name} does not import node_common"
        found = plumbing.findall(text)
        # (the hw node fills its reused frame messages' layout; it builds none of the plumbing)
        assert not [f for f in found if f != "MultiArrayDimension("], f"{path.name}: {found}"
    assert plumbing.search(common.read_text())


def _constraints(tmp: Path) -> Path:
    """requirements.txt as pip constraints (extras are not allowed there): the pinned versions the
    project's venv already installed, so pip takes them from its cache or the local index."""
    lines = []
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            lines.append(re.sub(r"\[[^\]]*\]", "", line))
    out = tmp / "constraints.txt"
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.full
def test_pip_install_of_the_model_package_into_a_fresh_venv_runs_mr_strut(tmp_path):
    """A venv without the system's or the project's site-packages; `pip install src/mr_strut_model`
    resolves every dependency from setup.py alone (from pip's cache or index, at the pinned
    versions) and the installed `mr-strut` answers --help and imports the workbench without ROS."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "AMENT_PREFIX_PATH")}
    # from a copy: building writes build/ and *.egg-info beside setup.py, never into the work tree
    source = tmp_path / "mr_strut_model"
    shutil.copytree(ROOT / "src/mr_strut_model", source,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "-c", str(_constraints(tmp_path)), str(source)],
                       env=env, capture_output=True, text=True, timeout=1200)
    if r.returncode != 0 and ("No matching distribution" in r.stderr or "Could not find a version" in r.stderr
                              or "NewConnectionError" in r.stderr):
        pytest.skip(f"package index not reachable: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr[-3000:]
    exe = venv / "bin" / "mr-strut"
    r = subprocess.run([str(exe), "--help"], env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "simulate" in r.stdout, r.stdout[-1000:] + r.stderr[-2000:]
    code = ("import mr_strut_model, mr_strut_model.workbench.validate, mr_strut_model.workbench.report, "
            "mr_strut_model.bagio, importlib.util as u; "
            f"assert mr_strut_model.__file__.startswith({str(venv)!r}), mr_strut_model.__file__; "
            "assert u.find_spec('rclpy') is None and u.find_spec('mr_strut_hw') is None; print('ok')")
    r = subprocess.run([str(py), "-c", code], env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout[-1000:] + r.stderr[-2000:]
    # the simulate command end to end on a tiny run (numba compiles in the fresh venv)
    csv = tmp_path / "in.csv"
    csv.write_text("time_s,displacement_m,current_a\n" + "".join(f"{k * 1e-3:.3f},{0.01 + 1e-4 * k:.6f},0.5\n"
                                                                  for k in range(200)))
    r = subprocess.run([str(exe), "simulate", str(csv), "--out", str(tmp_path / "out.csv")], env=env,
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0 and (tmp_path / "out.csv").is_file(), r.stderr[-2000:]


def test_the_demo_finds_the_twins_campaign_recorder_through_its_entry_point():
    """mr-strut demo records its campaign on the twin without importing mr_strut_hw by name:
    mr_strut_hw registers its fast campaign path in the group the demo reads."""
    from importlib.metadata import entry_points

    from mr_strut_hw import campaign
    from mr_strut_model.workbench import demo

    eps = entry_points(group="mr_strut_model.campaign_recorders")
    assert {ep.value for ep in eps} == {"mr_strut_hw.campaign:run_fast"}
    assert demo._campaign_recorder() is campaign.run_fast
    setup = (ROOT / "src/mr_strut_hw/setup.py").read_text()
    assert "'twin = mr_strut_hw.campaign:run_fast'" in setup
