"""The report in a real browser: headless Chromium (Debian's package) opens the index and a test's
interactive page from the files alone, with no network, logs no console message, and draws the
measured and the model traces.

``make test`` installs Chromium first when it is missing and apt-get can (``.ci/ensure_chromium``);
the tests skip, saying why, only where Chromium cannot be had.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench import report
from mr_strut_model.workbench import report_html as H

BAGS = ROOT / "bags"
TESTS = ("half_sine_a25mm_f3_i1", "quasi_steady_v0.1_i1", "sinusoid_a25mm_f1_i0")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--host-resolver-rules=MAP * ~NOTFOUND")  # any network request fails: the report must not need one
TIMEOUT_S = 90


def _chromium() -> str | None:
    for c in ("/usr/bin/chromium", shutil.which("chromium") or "", shutil.which("chromium-browser") or ""):
        if c and os.access(c, os.X_OK):
            return c
    return None


CHROMIUM = _chromium()
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="Chromium is not installed and could not be (make test runs .ci/ensure_chromium, "
                             "which installs Debian's chromium with apt-get as root)")


def _campaign():
    """Three reference bags when the checkout has them, else the same tests synthesised."""
    if all((BAGS / t).is_dir() for t in TESTS):
        from mr_strut_model.workbench.loading import load_campaign

        return load_campaign([BAGS / t for t in TESTS])
    from mr_strut_model.excitation import paper_campaign
    from mr_strut_model.workbench import demo

    planned = [r for r in paper_campaign() if r.name in TESTS]
    return demo.synthesize(demo.truth_parameters(["minor_loss"]), planned, seed=1)


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    runs = _campaign()
    base = load_parameter_set("identified")
    ml = base.with_effects(["minor_loss"])
    ml.set("k_minor", 2.5)
    out = tmp_path_factory.mktemp("browser") / "report"
    report.write_report(runs, out, models=[("baseline", base), ("+ minor_loss", ml)])
    return out


def _browse(page: Path, *extra: str) -> subprocess.CompletedProcess:
    """Chromium on a local file with a fresh profile; stdout/stderr captured."""
    with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        cmd = [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0", *extra,
               page.resolve().as_uri()]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S,
                              env={**os.environ, "HOME": profile})


def _console(stderr: str) -> list[str]:
    """The page's console messages (Chromium logs each as a CONSOLE line, whatever its level)."""
    return [ln for ln in stderr.splitlines() if ":CONSOLE" in ln or "Uncaught" in ln]


def _columns_of(img: np.ndarray, rgb: tuple[int, int, int], tol: float) -> int:
    """Number of pixel columns holding a pixel within ``tol`` of the colour ``rgb``."""
    px = img[..., :3].astype(float)
    if px.max() <= 1.0:
        px = px * 255.0
    near = np.max(np.abs(px - np.asarray(rgb, float)), axis=-1) <= tol
    return int(np.count_nonzero(near.any(axis=0)))


def _hex(c: str) -> tuple[int, int, int]:
    return int(c[1:3], 16), int(c[3:5], 16), int(c[5:7], 16)


@pytest.mark.parametrize("page", ["index.html", H.page_name(TESTS[0], "p_fluid")])
def test_page_loads_offline_with_no_console_message(report_dir, page):
    res = _browse(report_dir / page, "--dump-dom")
    assert res.returncode == 0, res.stderr[-2000:]
    assert not _console(res.stderr), "console: " + " | ".join(_console(res.stderr))
    assert "</html>" in res.stdout
    if page != "index.html":
        m = re.search(r'data-traces-drawn="(\d+)"', res.stdout)
        assert m, "Plotly.newPlot did not finish"
        n_traces = int(m.group(1))
        assert n_traces == 2 + 1 + 2 * 2  # inputs, measured, two models and their residuals
        assert res.stdout.count('class="js-line"') >= n_traces  # one SVG path per drawn line


def test_screenshot_shows_measured_and_model_traces(report_dir, tmp_path):
    import matplotlib.image as mpimg

    shot = tmp_path / "page.png"
    page = report_dir / H.page_name(TESTS[0], "p_fluid")
    res = _browse(page, f"--screenshot={shot}", "--window-size=1200,900", "--virtual-time-budget=5000",
                  "--hide-scrollbars")
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    assert not _console(res.stderr), "console: " + " | ".join(_console(res.stderr))
    img = mpimg.imread(shot)
    assert img.shape[0] >= 800 and img.shape[1] >= 1100
    # a trace crosses the plot (hundreds of pixel columns); a legend swatch alone spans ~30
    width = img.shape[1]
    measured = _columns_of(img, _hex(H.MEASURED_COLOUR), 40)
    baseline = _columns_of(img, _hex(H.RUNG_COLOURS[0]), 40)
    final = _columns_of(img, _hex(H.RUNG_COLOURS[1]), 40)
    assert measured > 0.3 * width, f"measured trace: {measured} columns"
    assert baseline > 0.3 * width, f"baseline model trace: {baseline} columns"
    assert final > 0.3 * width, f"final model trace: {final} columns"


def test_a_page_without_its_library_says_so_in_the_console(report_dir, tmp_path):
    """The console check has teeth: the same page with plotly.min.js missing logs an error."""
    broken = tmp_path / "broken"
    shutil.copytree(report_dir, broken)
    (broken / H.PLOTLY_JS).unlink()
    res = _browse(broken / H.page_name(TESTS[0], "p_fluid"), "--dump-dom")
    assert any("did not load" in ln for ln in _console(res.stderr))
    assert not re.search(r'data-traces-drawn="\d+"', res.stdout)
