"""Every executable starts through the ament index lookup `ros2 run` uses and stops on SIGINT.

colcon builds the workspace into a temporary prefix; each node executable is then started as
<prefix>/<pkg>/lib/<pkg>/<exe> (what `ros2 run <pkg> <exe>` resolves through the ament index),
with only that install on the paths, and must exit 0 on SIGINT.  CLIs answer --help.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_live_common import ROOT, NodeProc, domain_id
from test_replay import make_bag

NODES = {  # package: {executable: (extra ros args, log line that means "up")}
    "mr_strut_model": {"observer_node": ([], "observer ready"), "replay_node": (None, "replaying")},
    "mr_strut_controller": {"controller_node": ([], "controller ready")},
    "mr_strut_hw": {"hw_node": ([], "ready"), "recorder_node": (["-p", "bag_path:=BAGDIR"], "recording")},
}
CLIS = {"mr_strut_model": ["mr-strut"], "mr_strut_hw": ["campaign"]}


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    base = tmp_path_factory.mktemp("ws")
    colcon = shutil.which("colcon", path=str(ROOT / ".venv/bin")) or shutil.which("colcon")
    assert colcon, "colcon not found"
    env = dict(os.environ, PATH=f"{ROOT / '.venv/bin'}{os.pathsep}{os.environ['PATH']}")
    r = subprocess.run([colcon, "--log-base", str(base / "log"), "build", "--base-paths", str(ROOT / "src"),
                        "--build-base", str(base / "build"), "--install-base", str(base / "install")],
                       cwd=base, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return base / "install"


def _env(install: Path, offset: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    site = [str(p) for p in install.glob("*/lib/python3*/site-packages")]
    env["PYTHONPATH"] = os.pathsep.join(site)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(str(install / p) for p in NODES)
    env["ROS_DOMAIN_ID"] = str(domain_id(offset))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _lookup(env: dict[str, str], pkg: str, exe: str) -> Path:
    """The ament index lookup of `ros2 run`: <prefix>/share/ament_index/resource_index/packages/<pkg>."""
    for prefix in env["AMENT_PREFIX_PATH"].split(os.pathsep):
        if (Path(prefix) / "share/ament_index/resource_index/packages" / pkg).is_file():
            path = Path(prefix) / "lib" / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
            return path
    raise AssertionError(f"package {pkg} not in the ament index")


@pytest.mark.parametrize("pkg,exe", [(p, e) for p, d in NODES.items() for e in d])
def test_node_starts_and_stops_on_sigint(install, tmp_path, pkg, exe):
    env = _env(install, 51 + list(NODES).index(pkg) * 3 + list(NODES[pkg]).index(exe))
    path = _lookup(env, pkg, exe)
    args, ready = NODES[pkg][exe]
    if args is None:  # replay needs a bag
        make_bag(tmp_path / "bag")
        args = ["-p", f"bag:={tmp_path / 'bag'}", "-p", "loop:=true"]
    args = [a.replace("BAGDIR", str(tmp_path / "rec_bag")) for a in args]
    proc = NodeProc([str(path), "--ros-args", *args], env, tmp_path / f"{exe}.log")
    try:
        if ready:
            proc.wait_for(ready, 60)
        time.sleep(1.0)
        assert proc.p.poll() is None, proc.text()[-2000:]
    finally:
        code = proc.stop(signal.SIGINT)
    assert code == 0, f"{exe} exit {code}:\n{proc.text()[-2000:]}"
    assert "Traceback" not in proc.text(), proc.text()[-2000:]


@pytest.mark.parametrize("pkg,exe", [(p, e) for p, es in CLIS.items() for e in es])
def test_cli_found_and_answers_help(install, pkg, exe):
    if exe == "campaign" and not (ROOT / "src/mr_strut_hw/mr_strut_hw/campaign.py").exists():
        pytest.skip("mr_strut_hw.campaign not written yet (declared entry point)")
    env = _env(install, 70)
    path = _lookup(env, pkg, exe)
    r = subprocess.run([str(path), "--help"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-1000:]


def test_bad_start_parameters_exit_2(install, tmp_path):
    env = _env(install, 71)
    for pkg, exe, args, msg in (
            ("mr_strut_controller", "controller_node", ["-p", "mode:=turbo"], "unknown mode 'turbo'"),
            ("mr_strut_model", "replay_node", [], "parameter bag"),
            ("mr_strut_controller", "controller_node", ["-p", "status_rows:=0"], "status_rows"),
            ("mr_strut_controller", "controller_node", ["-p", "rt_priority:=120"], "rt_priority"),
            ("mr_strut_model", "observer_node", ["-p", "model_frames_samples:=0"], "model_frames_samples"),
            ("mr_strut_model", "observer_node", ["-p", "effects:=warp_drive"], "warp_drive")):
        r = subprocess.run([str(_lookup(env, pkg, exe)), "--ros-args", *args], env=env, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 2, (exe, r.stdout[-500:], r.stderr[-500:])
        assert msg in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
