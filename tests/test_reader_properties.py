"""The readers never crash: random corruptions of real files fed to the CSV
reader (``validate``) and the bag reader (``simulate``), in process through the CLI's main.

Truncation, flipped bytes, shuffled rows, swapped columns and unit changes: every outcome is
either exit 0 with the right run (the same samples where the corruption keeps them: columns in
another order, line ends; a prefix where the file was cut) and its output written, or exit 2 with
one line on stderr and nothing written; never a traceback, never a NumPy warning.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

from mr_strut_model.cli import main
from mr_strut_model.io_csv import read_columns, read_run, write_columns
from mr_strut_model.workbench.loading import load_source

# Hypothesis keeps a cache beside the working directory: not in the checkout
set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "mr_strut_hypothesis")

ROOT = Path(__file__).resolve().parents[1]
REF_BAG = ROOT / "bags" / "quasi_steady_v0.1_i1"
MEASURED = ("time_s", "displacement_m", "current_a", "velocity_m_s", "p_fluid_pa", "p_gas_pa", "force_n")
CHANNELS = ("time_s", "displacement_m", "current_a", "p_fluid_pa", "p_gas_pa", "force_n")
# what each unit change makes of a column, and the word the refusal must use
UNIT_CHANGES = {"time_s": (1e3, "ms"), "current_a": (1e3, "mA"), "p_fluid_pa": (1e-6, "MPa"),
                "p_gas_pa": (1e-5, "bar"), "displacement_m": (1e3, "mm"), "force_n": (1e-3, "kN")}
# bounded so that the test takes seconds; MR_STRUT_PROPERTY_EXAMPLES=500 for a longer hunt.  The
# bounded run draws the same examples every time (derandomised: a failure is reproduced by running
# it again); the longer hunt draws new ones, and Hypothesis prints the failing example it found.
EXAMPLES = int(os.environ.get("MR_STRUT_PROPERTY_EXAMPLES", "0"))


def _settings(examples: int) -> settings:
    return settings(max_examples=EXAMPLES or examples, deadline=None, database=None, derandomize=not EXAMPLES,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def real_csv(tmp_path_factory) -> Path:
    """A measured run as another tool writes it: 40 ms of the reference bag's stroke as CSV."""
    d = tmp_path_factory.mktemp("csv")
    assert main(["simulate", str(REF_BAG), "--out", str(d / "full.csv")]) == 0
    cols = read_columns(d / "full.csv", MEASURED)
    write_columns(d / "run.csv", {c: v[2000:2400] for c, v in cols.items()})
    return d / "run.csv"


def run_cli(capsys, argv: list[str]) -> tuple[int, str]:
    capsys.readouterr()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    numpy_warnings = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert not numpy_warnings, numpy_warnings
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        assert len(lines) == 1 and "error:" in lines[0], err
    return rc, (lines[0] if lines else "")


# -- CSV ------------------------------------------------------------------------------------------
@st.composite
def csv_corruptions(draw, original: bytes) -> tuple[str, bytes, object]:
    lines = original.decode().splitlines(keepends=True)
    kind = draw(st.sampled_from(["truncate", "flip", "shuffle_rows", "swap_columns", "units", "crlf"]))
    if kind == "truncate":
        k = draw(st.integers(0, len(original) - 1))
        return kind, original[:k], None
    if kind == "flip":
        data = bytearray(original)
        for _ in range(draw(st.integers(1, 4))):
            k = draw(st.integers(0, len(data) - 1))
            data[k] ^= draw(st.integers(1, 255))
        return kind, bytes(data), None
    if kind == "shuffle_rows":
        i = draw(st.integers(1, len(lines) - 2))
        j = draw(st.integers(1, len(lines) - 1).filter(lambda j: j != i))
        lines[i], lines[j] = lines[j], lines[i]
        return kind, "".join(lines).encode(), None
    if kind == "swap_columns":
        n = len(lines[0].split(","))
        order = draw(st.permutations(range(n)))
        out = [",".join(ln.rstrip("\n").split(",")[k] for k in order) + "\n" for ln in lines]
        return kind, "".join(out).encode(), None
    if kind == "units":
        column = draw(st.sampled_from(sorted(UNIT_CHANGES)))
        return kind, column.encode(), column
    return kind, original.replace(b"\n", b"\r\n"), None


@given(data=st.data())
@_settings(50)
def test_corrupted_csv_gives_the_right_run_or_one_line(real_csv, capsys, data):
    original = real_csv.read_bytes()
    kind, payload, column = data.draw(csv_corruptions(original))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        path = d / "run.csv"
        if kind == "units":
            cols = read_columns(real_csv, MEASURED)
            cols[column] = cols[column] * UNIT_CHANGES[column][0]
            write_columns(path, cols)
        else:
            path.write_bytes(payload)
        before = path.read_bytes()
        rc, line = run_cli(capsys, ["validate", str(path), "--no-fit", "--quiet", "--json", str(d / "v.json")])
        assert path.read_bytes() == before  # the input is never touched
        if rc == 2:
            assert sorted(p.name for p in d.iterdir()) == ["run.csv"], line  # nothing written
            assert kind not in ("swap_columns", "crlf"), (kind, line)
            if kind == "units":
                assert UNIT_CHANGES[column][1] in line, (column, line)
            return
        assert kind not in ("shuffle_rows", "units"), kind  # time going back, wrong units: refused
        assert sorted(p.name for p in d.iterdir()) == [".v.json.mr-strut-output.json", "run.csv", "v.json"]
        got, want = read_run(path), read_run(real_csv)
        for c in CHANNELS:
            g, w = getattr(got, c), getattr(want, c)
            if kind in ("swap_columns", "crlf"):
                np.testing.assert_array_equal(g, w, err_msg=c)
            elif kind == "truncate":  # a prefix; the last row may have been cut inside a number
                assert g.size <= w.size
                np.testing.assert_array_equal(g[:-1], w[:g.size - 1], err_msg=c)


# -- bags -----------------------------------------------------------------------------------------
@st.composite
def bag_corruptions(draw, mcap_size: int, meta_size: int) -> tuple[str, str, int, int]:
    kind = draw(st.sampled_from(["truncate", "flip", "flip_metadata", "truncate_metadata"]))
    size = meta_size if kind.endswith("metadata") else mcap_size
    k = draw(st.integers(0, size - 1))
    return kind, "metadata.yaml" if kind.endswith("metadata") else "mcap", k, draw(st.integers(1, 255))


@pytest.fixture(scope="module")
def reference_run():
    (run,) = load_source(REF_BAG, denoise_displacement=False)
    return run


@given(data=st.data())
@_settings(25)
def test_corrupted_bag_gives_the_right_run_or_one_line(capsys, reference_run, data):
    mcap = next(REF_BAG.glob("*.mcap"))
    kind, which, k, xor = data.draw(bag_corruptions(mcap.stat().st_size, (REF_BAG / "metadata.yaml").stat().st_size))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        bag = d / "bag"
        shutil.copytree(REF_BAG, bag)
        target = bag / mcap.name if which == "mcap" else bag / "metadata.yaml"
        raw = bytearray(target.read_bytes())
        if kind.startswith("truncate"):
            raw = raw[:k]
        else:
            raw[k] ^= xor
        target.write_bytes(bytes(raw))
        rc, line = run_cli(capsys, ["simulate", str(bag), "--out", str(d / "o.csv")])
        if rc == 2:
            assert sorted(p.name for p in d.iterdir()) == ["bag"], line  # nothing written
            assert "bag" in line
            return
        assert sorted(p.name for p in d.iterdir()) == [".o.csv.mr-strut-output.json", "bag", "o.csv"]
        got = read_columns(d / "o.csv", ("time_s", "displacement_m", "current_a"))
        n = got["time_s"].size
        assert n <= reference_run.n
        if kind == "truncate":  # what was flushed before the cut, sample for sample
            np.testing.assert_array_equal(got["displacement_m"], reference_run.displacement_m[:n])
            np.testing.assert_array_equal(got["current_a"], reference_run.current_a[:n])


def test_a_multi_chunk_bag_cut_to_half_its_length_is_refused_with_the_counts(capsys, tmp_path):
    """It was used with 1045 of its 2511 messages, without a word."""
    src = ROOT / "bags" / "stationary"  # about 40 zstd chunks
    bag = tmp_path / "cut"
    shutil.copytree(src, bag)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    for argv in (["simulate", str(bag), "--out", str(tmp_path / "o.csv")], ["validate", str(bag), "--no-fit"]):
        rc, line = run_cli(capsys, argv)
        assert rc == 2, line
        assert re.search(r"cut: holds (\d+) of the (\d+) messages its metadata.yaml lists", line), line
        stored, promised = map(int, re.search(r"holds (\d+) of the (\d+)", line).groups())
        assert 0 < stored < promised
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut"]
