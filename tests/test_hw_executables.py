"""`ros2 run mr_strut_hw <exe>` would find every executable: colcon build into a temporary
build/install base (with the controller, which the bring-up starts), then the ament index lookup
<prefix>/lib/<pkg>/<exe>; each node starts from
its installed script (config from the installed share/mr_strut_hw/config) and exits 0 on SIGINT."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from mr_strut_hw.testing import ROOT, Proc, domain_id, ros_env

EXES = ("hw_node", "recorder_node", "campaign", "bringup")


def test_installed_executables_start_and_stop(tmp_path):
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    assert colcon, "colcon not found"
    env = dict(os.environ, PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    r = subprocess.run([colcon, "--log-base", str(tmp_path / "log"), "build", "--base-paths", "src",
                        "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
                        "--packages-select", "mr_strut_model", "mr_strut_controller", "mr_strut_hw"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    install = tmp_path / "install"
    from ament_index_python.packages import get_package_prefix

    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(str(install / p) for p in ("mr_strut_hw", "mr_strut_model"))
    try:
        prefix = Path(get_package_prefix("mr_strut_hw"))
    finally:
        os.environ.pop("AMENT_PREFIX_PATH")
    assert prefix == install / "mr_strut_hw"
    for exe in EXES:
        path = prefix / "lib" / "mr_strut_hw" / exe
        assert path.is_file() and os.access(path, os.X_OK), path
    assert (prefix / "share/mr_strut_hw/config/hw_node.yaml").is_file()
    assert (prefix / "share/mr_strut_hw/config/truth_reference.yaml").is_file()
    assert (prefix / "share/mr_strut_hw/config/rig.yaml").is_file()
    assert (prefix / "share/mr_strut_hw/launch/rig.launch.py").is_file()
    site = [str(p) for p in install.glob("*/lib/python3*/site-packages")]
    env = ros_env(domain_id(5), pythonpath=site,
                  ament_prefix=[str(install / p) for p in ("mr_strut_hw", "mr_strut_model", "mr_strut_controller")])
    hw = Proc([str(prefix / "lib/mr_strut_hw/hw_node"), "--ros-args", "-p", "autostart:=active"], env,
              tmp_path / "hw.log")
    rec = Proc([str(prefix / "lib/mr_strut_hw/recorder_node"), "--ros-args", "-p", f"bag_path:={tmp_path / 'bag'}"],
               env, tmp_path / "rec.log")
    try:
        hw.wait_for("active: current commands accepted")
        rec.wait_for("recording")
        # still acquiring a moment later: a second autostart (a timer expiry the executor had
        # queued while configure ran) once tried to configure the active node and killed it
        time.sleep(1.0)
        assert hw.p.poll() is None and "Exception in" not in hw.text(), hw.text()[-2000:]
    finally:
        rc_hw, rc_rec = hw.stop(), rec.stop()
    assert rc_hw == 0 and "shut down: coil at 0 A" in hw.text(), hw.text()[-2000:]
    assert rc_rec == 0 and "bag closed" in rec.text(), rec.text()[-2000:]
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    r = subprocess.run([str(prefix / "lib/mr_strut_hw/campaign"), "--help"], env=env, capture_output=True, text=True)
    assert r.returncode == 0 and "--reference" in r.stdout
    r = subprocess.run([str(prefix / "lib/mr_strut_hw/bringup"), "--help"], env=env, capture_output=True, text=True)
    assert r.returncode == 0 and "--params-file" in r.stdout
