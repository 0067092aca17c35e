"""Test set-up: import the three packages from src/ (also works before `colcon build`)."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("mr_strut_model", "mr_strut_hw", "mr_strut_controller"):
    p = str(ROOT / "src" / pkg)
    if p not in sys.path:
        sys.path.insert(0, p)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def pytest_configure(config):
    config.addinivalue_line("markers", "full: long sweep, run by `make test-full` only")
