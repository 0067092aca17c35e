"""``mr-strut validate``: loading, segmentation, JSON keys, the ladder, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mr_strut_model import frames
from mr_strut_model.cli import main as cli_main
from mr_strut_model.dataset import CHANNELS
from mr_strut_model.excitation import paper_campaign
from mr_strut_model.io_csv import write_columns
from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench.identify import simulate_runs
from mr_strut_model.workbench.loading import load_campaign

DOCUMENTED = ("time_s", "displacement_m", "current_a", "p_fluid_pa", "p_gas_pa")
# one test of every kind, and strokes at the slowest and fastest speeds
PICK = ("stationary", "quasi_steady_v0.01_i0", "quasi_steady_v0.4_i1", "step_velocity_v0.1_i0.5",
        "sinusoid_a25mm_f0.5_i0.5", "sinusoid_a10mm_f0.5_i0.5", "half_sine_a25mm_f3_i0", "half_sine_a25mm_f3_i1",
        "current_step_v0.1_i0.5_to2")


@pytest.fixture(scope="module")
def measured():
    runs = [r for r in paper_campaign() if r.name in PICK]
    truth = load_parameter_set("identified")
    preds = simulate_runs(truth, runs)
    rng = np.random.default_rng(11)
    for r in runs:
        p = preds[r.name]
        r.displacement_m = r.displacement_m + rng.normal(0.0, 2e-6, r.n)  # LVDT noise
        r.current_a = r.current_a + rng.normal(0.0, 3e-3, r.n)
        r.p_fluid_pa = p.p_fluid_pa + rng.normal(0.0, 5e3, r.n)
        r.p_gas_pa = p.p_gas_pa + rng.normal(0.0, 5e3, r.n)
        r.force_n = p.force_n + rng.normal(0.0, 10.0, r.n)
    return runs


def write_documented(path, run, columns=DOCUMENTED):
    write_columns(path, {c: getattr(run, c) for c in columns})


def test_csv_directory_with_only_documented_columns_is_segmented_into_kinds(tmp_path, measured):
    d = tmp_path / "campaign"
    for i, r in enumerate(measured):
        write_documented(d / ("sub" if i % 2 else "") / f"run{i:02d}.csv", r)  # nested: found recursively
    runs = load_campaign([str(d)])
    assert len(runs) == len(measured)
    by_file = {r.meta["source"].rsplit("/", 1)[-1]: r for r in runs}
    for i, orig in enumerate(measured):
        got = by_file[f"run{i:02d}.csv"]
        assert got.kind == orig.kind, (orig.name, got.kind)
        assert got.meta.get("segmented") is True
    step = by_file[f"run{PICK.index('current_step_v0.1_i0.5_to2'):02d}.csv"]
    assert step.meta["current_after_a"] == pytest.approx(2.0, abs=0.02)


def test_a_recording_of_several_tests_is_cut_at_the_rests(measured):
    from mr_strut_model.dataset import TestRun
    from mr_strut_model.workbench.segment import segment_run

    parts = [r for r in measured if r.name in ("quasi_steady_v0.4_i1", "half_sine_a25mm_f3_i0",
                                                "step_velocity_v0.1_i0.5")]
    # concatenated with rests in between: 0.5 s rest with the current off (the valve open, so the
    # chambers settle to the gas pressure), a slow 1 s return to x = 0, 1 s rest
    cols = {c: [] for c in ("displacement_m", "current_a", "p_fluid_pa", "p_gas_pa")}
    for r in parts:
        x1 = r.displacement_m[-1]
        smooth = x1 * 0.5 * (1.0 + np.cos(np.pi * np.linspace(0.0, 1.0, 10000)))  # raised-cosine move
        back = np.concatenate([np.full(5000, x1), smooth, np.zeros(10000)])
        settled = {"displacement_m": back, "current_a": np.zeros(back.size),
                   "p_fluid_pa": np.full(back.size, r.p_gas_pa[-1]), "p_gas_pa": np.full(back.size, r.p_gas_pa[-1])}
        for c in cols:
            cols[c].append(np.concatenate([getattr(r, c), settled[c]]))
    arr = {c: np.concatenate(v) for c, v in cols.items()}
    t = np.arange(arr["displacement_m"].size) * 1e-4
    from mr_strut_model.dataset import estimate_velocity

    raw = TestRun("raw", t, arr["displacement_m"], estimate_velocity(t, arr["displacement_m"]), arr["current_a"],
                  arr["p_fluid_pa"], arr["p_gas_pa"])
    pieces = segment_run(raw)
    kinds = [p.kind for p in pieces]
    # each test, and each slow return stroke as its own quasi-steady piece (the half-sine ends at 0);
    # the current changes at rest between tests (1 A -> 0.5 A -> 0 A) make no current_step
    assert kinds == ["quasi_steady", "quasi_steady", "step_velocity", "quasi_steady", "half_sine"], kinds
    assert pieces[1].meta["speed_m_s"] < 0  # the return is an extension stroke
    assert sum(p.n for p in pieces) == raw.n
    # with the plug still locked in the rests (current on, a trapped pressure difference) the
    # model could not restart there: the recording stays one piece rather than being cut
    locked = TestRun("locked", t, raw.displacement_m, raw.velocity_m_s, np.full(t.size, 1.0),
                     raw.p_fluid_pa + 3e5, raw.p_gas_pa)
    assert len(segment_run(locked)) == 1


@pytest.mark.parametrize("case", ["missing_column", "nan", "inf", "time", "mpa", "bar", "mm", "flipped", "ma", "kn",
                                  "tension", "stroke", "bag_file", "bag_dir", "empty_dir"])
def test_bad_input_exits_2_with_one_line_and_no_json(tmp_path, capsys, measured, case):
    r = measured[1]
    src = tmp_path / "in"
    src.mkdir()
    good = src / "good.csv"
    write_documented(good, measured[2])
    bad = src / "bad.csv"
    cols = {c: getattr(r, c).copy() for c in DOCUMENTED}
    if case == "missing_column":
        del cols["p_gas_pa"]
    elif case == "nan":
        cols["p_fluid_pa"][100] = math.nan
    elif case == "inf":
        cols["displacement_m"][7] = math.inf
    elif case == "time":
        cols["time_s"][50] = cols["time_s"][49]
    elif case == "mpa":
        cols["p_fluid_pa"] = cols["p_fluid_pa"] / 1e6
        cols["p_gas_pa"] = cols["p_gas_pa"] / 1e6
    elif case == "bar":
        cols["p_gas_pa"] = cols["p_gas_pa"] / 1e5
    elif case == "mm":
        cols["displacement_m"] = cols["displacement_m"] * 1e3
    elif case == "flipped":  # an extension-positive displacement sensor
        cols["displacement_m"] = -cols["displacement_m"]
    elif case == "stroke":  # 0 .. 70 mm on a 60 mm stroke: no model geometry there (chamber 2 empties)
        cols["displacement_m"] = cols["displacement_m"] * 7.0
    elif case == "ma":
        cols["current_a"] = (cols["current_a"] + 1.0) * 1e3  # a 1 A run logged in mA
    elif case == "kn":
        cols["force_n"] = r.force_n / 1e3
    elif case == "tension":  # a tension-positive load cell
        cols["force_n"] = -r.force_n
    if case in ("bag_file", "bag_dir", "empty_dir"):
        bad = src / "broken.mcap"
        if case == "bag_file":
            bad.write_bytes(b"\x89MCAP0\r\n" + b"not really a bag" * 10)
        elif case == "bag_dir":
            bad = src / "broken_bag"
            bad.mkdir()
            (bad / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
        else:
            bad = tmp_path / "nothing_here"
            bad.mkdir()
    else:
        write_columns(bad, cols)
    out = tmp_path / "out" / "v.json"
    rc = cli_main(["validate", str(src if case != "empty_dir" else bad), "--json", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert (bad.name in err) or (case == "empty_dir" and "nothing_here" in err), err
    assert not out.exists()
    assert not out.parent.exists() or not any(out.parent.iterdir())
    want = {"missing_column": "p_gas_pa", "nan": "not finite", "inf": "not finite", "time": "does not increase",
            "mpa": "MPa", "bar": "looks like", "mm": "looks like mm", "flipped": "never positive",
            "ma": "looks like mA", "kn": "looks like kN", "tension": "force_n has the opposite sign of Eq 1",
            "stroke": "outside the rig's stroke 0 .. 0.06 m",
            "bag_file": "", "bag_dir": "",
            "empty_dir": "no bags or CSV"}[case]
    assert want in err, err


def test_fast_extension_with_mostly_negative_force_is_not_taken_for_a_flipped_load_cell(tmp_path):
    """At 0.4 m/s extension and 2 A chamber 2 falls ~1.8 MPa below the gas and the true force is
    negative most of the run: the sign check compares with Eq 1, not with zero."""
    from mr_strut_model.strut import StrutModel

    fs = 10_000.0
    t = np.arange(int(0.1 * fs)) / fs
    v = np.where(t < 0.02, -0.4 * t / 0.02, -0.4)
    x = 0.055 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fs)])
    pr = StrutModel(load_parameter_set("identified")).simulate(t, x, v, np.full_like(t, 2.0))
    assert np.median(pr.force_n) < -1000.0
    path = tmp_path / "extension.csv"
    write_columns(path, {"time_s": t, "displacement_m": x, "current_a": np.full_like(t, 2.0),
                         "p_fluid_pa": pr.p_fluid_pa, "p_gas_pa": pr.p_gas_pa, "force_n": pr.force_n})
    (run,) = load_campaign([str(path)])
    np.testing.assert_array_equal(run.force_n, pr.force_n)


def _bag(path, run, custom):
    from mr_strut_model import bagio

    labels = frames.DAQ_CHANNELS
    t0 = 1.7e9
    n = 10
    with bagio.BagWriter(path, custom_data=custom) as w:
        w.add_topic("/strut/daq/frames", "std_msgs/msg/Float64MultiArray")
        for k in range(run.n // n):
            s = slice(k * n, (k + 1) * n)
            block = np.vstack([run.time_s[s] + t0, np.arange(s.start, s.stop, dtype=float), run.displacement_m[s],
                               run.velocity_m_s[s], run.current_a[s], run.current_a[s], run.p_fluid_pa[s],
                               run.p_gas_pa[s], run.force_n[s], run.displacement_m[s]])
            assert block.shape[0] == len(labels)
            dims, flat = frames.pack(labels, block)
            w.write("/strut/daq/frames", int((run.time_s[s.start] + t0) * 1e9),
                    bagio.encode_float64_multiarray(dims, flat))
    return path


def test_bags_load_with_their_test_kind_and_validate_writes_the_json(tmp_path, capsys, measured):
    pytest.importorskip("mr_strut_model.bagio")
    d = tmp_path / "bags"
    d.mkdir()
    runs = {r.name: r for r in measured}
    _bag(d / "qs", runs["quasi_steady_v0.4_i1"], {"test_kind": "quasi_steady", "test_name": "qs_fast"})
    _bag(d / "hs", runs["half_sine_a25mm_f3_i0"], {"test_kind": "hold"})  # an unknown kind: segmented
    write_documented(d / "step.csv", runs["current_step_v0.1_i0.5_to2"])
    loaded = {r.name: r for r in load_campaign([str(d)])}
    assert loaded["qs_fast"].kind == "quasi_steady" and "segmented" not in loaded["qs_fast"].meta
    assert loaded["hs"].kind == "half_sine"
    assert loaded["step"].kind == "current_step"
    assert loaded["qs_fast"].n == runs["quasi_steady_v0.4_i1"].n // 10 * 10
    assert loaded["qs_fast"].time_s[0] == 0.0
    out = tmp_path / "v.json"
    rc = cli_main(["validate", str(d), "--no-fit", "--json", str(out), "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "qs_fast" in text and "where it fails" in text
    data = json.loads(out.read_text())
    for key in ("tests", "overall", "parameters", "stderr", "breakdown", "ladder", "notes", "residuals"):
        assert key in data
    names = {t["name"] for t in data["tests"]}
    assert names == {"qs_fast", "hs", "step"}
    for t in data["tests"]:
        # bags carry force; the CSV has the documented required columns only
        assert set(t["fit_percent"]) == ({"p_fluid", "p_gas"} if t["name"] == "step" else set(CHANNELS))
        # the data are the identified model plus noise: with --no-fit --params identified
        # every pressure channel fits (pressure noise 5 kPa on MPa-scale signals)
        assert t["fit_percent"]["p_fluid"] > 95.0, t
        assert t["nrmse"]["p_fluid"] == pytest.approx(1 - t["fit_percent"]["p_fluid"] / 100)
        assert "white" in t["resid"]["p_fluid"]
    for g in ("velocity_band_m_s", "current_a", "direction", "regime"):
        assert g in data["breakdown"]
    assert {"compression", "extension"} <= set(data["breakdown"]["direction"])
    assert {"transient", "steady"} <= set(data["breakdown"]["regime"])
    assert data["ladder"][0]["model"] == "baseline"


def test_validate_fits_and_shows_the_ladder(tmp_path, capsys, measured):
    d = tmp_path / "c"
    for r in measured:
        if r.kind in ("quasi_steady", "half_sine"):
            write_columns(d / f"{r.name}.csv", {c: getattr(r, c) for c in DOCUMENTED + ("velocity_m_s", "force_n")})
    out = tmp_path / "v.json"
    rc = cli_main(["validate", str(d), "--params", "initial", "--effects", "minor_loss", "--json", str(out),
                   "--quiet"])
    assert rc == 0
    data = json.loads(out.read_text())
    text = capsys.readouterr().out
    assert "error ladder" in text
    assert [s["model"] for s in data["ladder"]] == ["baseline", "+minor_loss"]
    assert "k_minor" in data["parameters"] and "k_minor" in data["stderr"]
    # no stationary, step, sinusoid or current-step test here: the notes say what cannot be identified
    notes = " ".join(data["notes"])
    for n in ("va0_m3", "tau_m_s"):
        assert n in notes
    # the fit brings the initial parameters toward the data (identified + noise), though va0 keeps its
    # start value (no stationary test) and so limits the gas-side fit
    from mr_strut_model.workbench import sensitivity as S
    from mr_strut_model.workbench.scoring import campaign_errors

    runs = load_campaign([str(d)])
    camp = S.Campaign.build(runs)
    before = campaign_errors(camp, S.simulate(load_parameter_set("initial"), runs))["fit_percent"]
    after = data["overall"]["fit_percent"]
    assert after["p_fluid"] > 90.0 and after["p_fluid"] > before["p_fluid"] + 10.0, (before, after)
    # the staged baseline keeps va0 (no hold to take it from); the +minor_loss rung is the
    # diagnosis' fit, which frees every baseline parameter
    assert data["ladder"][0]["parameters"]["va0_m3"] == load_parameter_set("initial")["va0_m3"]
    assert set(data["free"]) >= {"va0_m3", "k_minor"}
    for s in data["ladder"]:
        assert set(s["tests"]) == {t["name"] for t in data["tests"]}


@pytest.mark.parametrize("command", ["validate", "diagnose", "report"])
def test_every_workbench_command_refuses_a_run_beyond_the_stroke(tmp_path, capsys, measured, command):
    """Past the stroke the model has no geometry (chamber 2 empties, the prediction is NaN): each
    command that fits says so in one line before any fit, instead of a solver's traceback."""
    r = measured[1]
    cols = {c: getattr(r, c).copy() for c in DOCUMENTED}
    cols["displacement_m"] = cols["displacement_m"] * 12.0  # 0 .. 120 mm
    bad = tmp_path / "long_stroke.csv"
    write_columns(bad, cols)
    out = tmp_path / "out"
    args = {"validate": ["--json", str(out / "v.json")], "diagnose": ["--json", str(out / "d.json")],
            "report": ["--out", str(out / "report")]}[command]
    assert cli_main([command, str(bad), *args, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and "outside the rig's stroke 0 .. 0.06 m" in err, err
    assert not out.exists()


def test_a_run_the_model_cannot_simulate_is_named_before_any_fit(tmp_path, capsys, measured, monkeypatch):
    """A prediction that is not finite with the start parameters (from a NaN start every fitter's
    step is NaN: scipy stopped with 'Residuals are not finite', diagnose crashed in brentq) is
    refused in one line naming the file and the run."""
    from mr_strut_model.workbench import identify

    src = tmp_path / "in"
    src.mkdir()
    for r in measured[1:3]:
        write_documented(src / f"{r.name}.csv", r)
    real = identify.simulate_run

    def failing(params, run, *a, **k):
        pred = real(params, run, *a, **k)
        if run.name.startswith(measured[2].name):
            pred.p_fluid_pa[run.n // 2:] = np.nan
        return pred

    monkeypatch.setattr(identify, "simulate_run", failing)
    out = tmp_path / "out" / "v.json"
    assert cli_main(["validate", str(src), "--json", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{measured[2].name}.csv" in err, err
    assert "the model's p_fluid prediction is not finite from t = " in err and "(identified)" in err, err
    assert not out.exists()


def test_a_run_whose_channels_never_move_is_reported_not_crashed(tmp_path, capsys):
    """A logger left running at rest, transducers steady to the last digit: no channel has a
    spread, so the relative errors are undefined; they print as '-', not a crash."""
    from mr_strut_model.cli import main

    t = np.arange(0.0, 0.02, 1e-4)
    write_columns(tmp_path / "rest.csv", {"time_s": t, "displacement_m": np.zeros_like(t),
                                          "current_a": np.zeros_like(t), "p_fluid_pa": np.full_like(t, 7.5e5),
                                          "p_gas_pa": np.full_like(t, 7.5e5), "force_n": np.full_like(t, 600.0)})
    assert main(["validate", str(tmp_path / "rest.csv"), "--no-fit", "--quiet"]) == 0
    assert "where it fails" in capsys.readouterr().out
