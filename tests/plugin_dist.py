"""Helper for the plug-in tests (no tests here): a throwaway distribution whose one module is an
effect plug-in, declared in the entry-point group mr_strut_model.effects and installed with pip
into a directory that a fresh interpreter gets on its path."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path


def install_effect_distribution(root: Path, effect: str, source: str, version: str = "0.1") -> dict[str, str]:
    """Write and pip-install (into ``root/site``, replacing an earlier version) a distribution
    ``<effect>-plugin`` whose package ``<effect>_pkg`` holds ``source`` and is the entry point
    ``<effect>``; returns the environment a subprocess finds it with."""
    src = root / "src"
    pkg = src / f"{effect}_pkg"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text(source)
    (src / "pyproject.toml").write_text(textwrap.dedent(f"""
        [build-system]
        requires = ["setuptools"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "{effect.replace('_', '-')}-plugin"
        version = "{version}"
        [project.entry-points."mr_strut_model.effects"]
        {effect} = "{effect}_pkg"
        [tool.setuptools]
        packages = ["{effect}_pkg"]
    """))
    site = root / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                    "--upgrade", "--target", str(site), str(src)], check=True, timeout=600)
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]))
