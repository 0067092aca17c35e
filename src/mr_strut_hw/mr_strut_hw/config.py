"""Locating and reading the YAML files of ``share/mr_strut_hw/config`` (ROS-free).

Configs are looked up by name in the installed share directory (ament index), then in this
package's source tree, or taken as a path.  Every reader validates types and required keys and
raises :class:`HwConfigError` with one line naming the file and the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mr_strut_model.params import read_yaml_mapping

from .errors import HwConfigError

PACKAGE = "mr_strut_hw"
SOURCE_CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


def config_dirs() -> list[Path]:
    """Candidate config directories: this package's source tree (running from a checkout or an
    editable install), then the installed ``share/mr_strut_hw/config`` found through the ament index."""
    dirs: list[Path] = [SOURCE_CONFIG_DIR] if SOURCE_CONFIG_DIR.is_dir() else []
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(PACKAGE)) / "config")
    except (ImportError, LookupError, ValueError, OSError):  # no ament index / package not installed
        pass
    return dirs


def find_config(name_or_path: str | Path) -> Path:
    """A config file by path, or by file name in the config directories."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if len(p.parts) == 1:
        candidates = [p.name] if p.suffix else [p.name + ".yaml", p.name]
        for d in config_dirs():
            for c in candidates:
                if (d / c).is_file():
                    return d / c
    raise HwConfigError(f"{name_or_path}: config file not found (looked in {', '.join(map(str, config_dirs()))})")


def read_yaml(path: Path) -> Mapping[str, Any]:
    return read_yaml_mapping(path, HwConfigError)


def section(data: Mapping[str, Any], key: str, where: str, required: bool = True) -> Mapping[str, Any]:
    val = data.get(key)
    if val is None:
        if required:
            raise HwConfigError(f"{where}: missing section '{key}'")
        return {}
    if not isinstance(val, Mapping):
        raise HwConfigError(f"{where}: '{key}' must be a mapping, got {type(val).__name__}")
    return val


def number(data: Mapping[str, Any], key: str, where: str, default: float | None = None,
           lower: float = -math.inf, upper: float = math.inf) -> float:
    """A finite float in [lower, upper]; a missing key takes ``default`` (or is refused if None)."""
    if key not in data or data[key] is None:
        if default is None:
            raise HwConfigError(f"{where}: missing key '{key}'")
        return float(default)
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise HwConfigError(f"{where}: '{key}' = {v!r} is not a number")
    v = float(v)
    if not math.isfinite(v) or v < lower or v > upper:
        raise HwConfigError(f"{where}: '{key}' = {v:g} is out of range [{lower:g}, {upper:g}]")
    return v


def integer(data: Mapping[str, Any], key: str, where: str, default: int | None = None,
            lower: int = -(2 ** 62), upper: int = 2 ** 62) -> int:
    if key not in data or data[key] is None:
        if default is None:
            raise HwConfigError(f"{where}: missing key '{key}'")
        return int(default)
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise HwConfigError(f"{where}: '{key}' = {v!r} is not an integer")
    if v < lower or v > upper:
        raise HwConfigError(f"{where}: '{key}' = {v} is out of range [{lower}, {upper}]")
    return int(v)


def string(data: Mapping[str, Any], key: str, where: str, default: str | None = None) -> str:
    if key not in data or data[key] is None:
        if default is None:
            raise HwConfigError(f"{where}: missing key '{key}'")
        return default
    v = data[key]
    if not isinstance(v, str):
        raise HwConfigError(f"{where}: '{key}' = {v!r} is not a string")
    return v


def boolean(data: Mapping[str, Any], key: str, where: str, default: bool | None = None) -> bool:
    if key not in data or data[key] is None:
        if default is None:
            raise HwConfigError(f"{where}: missing key '{key}'")
        return default
    v = data[key]
    if not isinstance(v, bool):
        raise HwConfigError(f"{where}: '{key}' = {v!r} is not true/false")
    return v


def pair(data: Mapping[str, Any], key: str, where: str) -> tuple[float, float]:
    v = data.get(key)
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or any(isinstance(e, bool) or not isinstance(e, (int, float)) for e in v)):
        raise HwConfigError(f"{where}: '{key}' must be a list of two numbers [low, high], got {v!r}")
    lo, hi = float(v[0]), float(v[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise HwConfigError(f"{where}: '{key}' = [{lo:g}, {hi:g}] must be finite with low < high")
    return lo, hi
