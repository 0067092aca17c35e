"""ROS-free parts of mr_strut_hw: safety, sensor model, twin vs model, protocols, configs, nidaq, campaign."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from mr_strut_hw.acquisition import Acquisition
from mr_strut_hw.backends import make_backend
from mr_strut_hw.backends.nidaq import AI_CHANNELS, NidaqBackend, load_nidaq_config
from mr_strut_hw.backends.sim import SimBackend
from mr_strut_hw.errors import BackendError, HwConfigError
from mr_strut_hw.gaps import GapCounter
from mr_strut_hw.protocols import by_name, campaign_protocols, from_run
from mr_strut_hw.safety import SafetyLimits, SafetySupervisor, clamp_current
from mr_strut_hw.sensor import SensorModel
from mr_strut_hw.testing import ROOT, SRC_PATHS, domain_id
from mr_strut_hw.twin import Twin, load_truth
from mr_strut_model.excitation import paper_campaign
from mr_strut_model.frames import DAQ_CHANNELS
from mr_strut_model.strut import StrutModel

CH = {n: k for k, n in enumerate(DAQ_CHANNELS)}


# -- safety ------------------------------------------------------------------------------------
def test_current_clamped_and_counted():
    assert clamp_current(float("nan"), 2.39) == (0.0, "nan")
    assert clamp_current(-0.1, 2.39) == (0.0, "negative")
    assert clamp_current(3.0, 2.39) == (2.39, "above_limit")
    assert clamp_current(1.0, 2.39) == (1.0, None)
    s = SafetySupervisor()
    s.set_enabled(True)
    for v in (float("nan"), -1.0, 9.0, 1.0, float("inf"), float("-inf")):
        s.command(v, now_s=0.0)
    c = s.counters
    assert (c.received, c.nan, c.negative, c.above_limit) == (6, 1, 2, 2)
    assert np.all(s.output(0.0, 10) == 0.0)  # the last command (-inf) was clamped to 0 A
    s.command(9.0, 0.0)
    assert np.all(s.output(0.0, 10) == 2.39)
    sched = s.output(0.0, 4, np.array([np.nan, -1.0, 1.0, 5.0]))
    assert list(sched) == [0.0, 0.0, 1.0, 2.39] and s.counters.clamped == 9


def test_watchdog_and_enable():
    s = SafetySupervisor(SafetyLimits(watchdog_timeout_s=0.1))
    s.command(1.0, 0.0)
    assert np.all(s.output(0.0, 3) == 0.0), "not enabled (inactive): 0 A"
    s.set_enabled(True)
    assert np.all(s.output(0.0, 3) == 0.0), "the command from before activation is dropped"
    s.command(1.0, 1.0)
    assert np.all(s.output(1.09, 3) == 1.0)
    assert np.all(s.output(1.11, 3) == 0.0) and s.watchdog_trips == 1
    s.command(0.5, 2.0)
    assert np.all(s.output(2.05, 3) == 0.5)
    s.set_enabled(False)
    assert np.all(s.output(2.05, 3) == 0.0)


@pytest.mark.parametrize("ch,value,kind", [("p_fluid_pa", 21e6, "over_pressure"), ("p_gas_pa", 25e6, "over_pressure"),
                                           ("displacement_m", 0.07, "over_travel"), ("force_n", -3e4, "actuator_limit"),
                                           ("velocity_m_s", 1.5, "actuator_limit")])
def test_faults_latch_until_reset(ch, value, kind):
    s = SafetySupervisor()
    s.set_enabled(True)
    s.command(1.0, 0.0)
    block = {n: np.zeros(10) for n in DAQ_CHANNELS}
    block["sample_index"] = np.arange(10.0)
    block[ch][6:] = value
    new = s.check(block)
    assert [f.kind for f in new] == [kind] and new[0].sample_index == 8  # debounced: 3 samples
    assert np.all(s.output(0.0, 5) == 0.0) and s.faulted
    s.command(1.0, 0.0)
    assert np.all(s.output(0.0, 5) == 0.0), "latched: commands do not bring the current back"
    assert len(s.reset()) == 1 and not s.faulted
    s.command(1.0, 0.0)
    assert np.all(s.output(0.0, 5) == 1.0)


def test_fast_all_clear_check_gives_the_full_checks_faults():
    """The check's shortcut (a block with nothing near a limit, from each channel's min and max)
    latches exactly what the sample-by-sample check does: blocks near, at and beyond every limit,
    with NaNs, and violations that run on from one block into the next (debounce)."""
    rng = np.random.default_rng(7)
    lim = SafetyLimits()
    edge = {"p_fluid_pa": lim.p_max_gauge_pa, "p_gas_pa": lim.p_max_gauge_pa, "displacement_m": lim.x_max_m,
            "force_n": -lim.force_max_n, "velocity_m_s": lim.velocity_max_m_s}
    for trial in range(200):
        fast, full = SafetySupervisor(lim), SafetySupervisor(lim)
        full._all_clear = lambda block, table: False  # the full check only
        for k in range(4):
            block = {n: np.zeros(10) for n in DAQ_CHANNELS}
            block["sample_index"] = np.arange(10.0) + 10 * k
            block["time_s"] = block["sample_index"] / 1e4
            ch = list(edge)[trial % 5]
            if rng.random() < 0.7:
                a, b = sorted(rng.integers(0, 11, 2))
                block[ch][a:b] = edge[ch] * rng.choice([0.999, 1.0, 1.001])
            if rng.random() < 0.1:
                block[ch][rng.integers(0, 10)] = np.nan
            got, want = fast.check(dict(block)), full.check(dict(block))
            assert [(f.kind, f.sample_index) for f in got] == [(f.kind, f.sample_index) for f in want]
            assert fast._over == full._over


def test_protocol_test_starts_when_the_node_is_activated():
    """current_source = protocol: while inactive the actuator holds the test's start at rest at
    0 A and the schedule waits; activated, the test runs from its first sample."""
    be = SimBackend(load_truth("truth_ideal"), realtime=False, t0_s=0.0)
    sup = SafetySupervisor(SafetyLimits())
    proto = by_name("current_step_v0.1_i0.5_to2")
    acq = Acquisition(be, sup, proto, current_source="protocol")
    acq.open()
    idle = np.concatenate([acq.step()[0] for _ in range(5)], axis=1)
    assert proto.position == 0
    assert np.all(idle[CH["x_demand_m"]] == proto.x_demand_m[0]) and np.all(idle[CH["current_cmd_a"]] == 0.0)
    sup.set_enabled(True)
    run = np.concatenate([acq.step()[0] for _ in range(20)], axis=1)
    np.testing.assert_array_equal(run[CH["x_demand_m"]], proto.x_demand_m[:200])
    np.testing.assert_array_equal(run[CH["current_cmd_a"]], proto.current_a[:200])


def test_acquisition_fault_zero_current_from_next_block():
    truth = load_truth("truth_ideal")
    be = SimBackend(truth, realtime=False, t0_s=0.0)
    sup = SafetySupervisor(SafetyLimits(p_max_gauge_pa=2.0e6))  # a low threshold the 2 A test reaches
    sup.set_enabled(True)
    acq = Acquisition(be, sup, by_name("quasi_steady_v0.4_i2"), current_source="protocol")
    acq.open()
    blocks, fault_at = [], None
    while not acq.protocol.done and len(blocks) < 1000:
        b, f = acq.step()
        blocks.append(b)
        if f and fault_at is None:
            fault_at = len(blocks)
    assert fault_at is not None
    data = np.concatenate(blocks, axis=1)
    assert np.all(data[CH["current_cmd_a"], fault_at * 10:] == 0.0)
    assert np.any(data[CH["current_cmd_a"], :fault_at * 10] == 2.0)
    assert np.all(np.diff(data[CH["x_demand_m"], fault_at * 10:]) == 0.0), "actuator demand frozen"


# -- sensor model --------------------------------------------------------------------------------
def test_sensor_quantisation_saturation_and_seed():
    spec = {"seed": 3, "channels": {"p_fluid_pa": {"noise_std": 1000.0, "range": [0.0, 21e6], "bits": 16}}}
    truth = {"p_fluid_pa": np.array([-5e5, 0.0, 1.234567e6, 20.99e6, 30e6])}
    a = SensorModel.from_mapping(spec, "t").apply(truth)["p_fluid_pa"]
    lsb = 21e6 / 65535
    assert a[0] == 0.0 and a[-1] == 21e6, "saturates at the transducer range"
    assert np.allclose(a / lsb, np.rint(a / lsb), atol=1e-6), "16-bit codes"
    b = SensorModel.from_mapping(spec, "t").apply(truth)["p_fluid_pa"]
    assert np.array_equal(a, b), "seeded"
    # chunking does not change the noise
    m1, m2 = SensorModel.from_mapping(spec, "t"), SensorModel.from_mapping(spec, "t")
    x = np.full(100, 5e6)
    one = m1.apply({"p_fluid_pa": x})["p_fluid_pa"]
    two = np.concatenate([m2.apply({"p_fluid_pa": x[:37]})["p_fluid_pa"],
                          m2.apply({"p_fluid_pa": x[37:]})["p_fluid_pa"]])
    assert np.array_equal(one, two) and np.std(one) > 0.5 * 1000
    with pytest.raises(HwConfigError, match="unknown sensor channel 'p_oil_pa'"):
        SensorModel.from_mapping({"channels": {"p_oil_pa": {}}}, "t")


# -- one physics, two users ----------------------------------------------------------------------
@pytest.mark.parametrize("k, method", [(0, "rk4"), (13, "rk4"), (23, "rk4"), (26, "rk4"), (29, "rk4"),
                                       (23, "ab2"), (26, "ab2")])
def test_twin_reproduces_strut_model_simulate(k, method):
    """All effects off, noise off: the twin equals StrutModel.simulate (what `mr-strut simulate` runs),
    with either integrator (a truth config's ``method``)."""
    import dataclasses

    run = paper_campaign()[k]
    truth = dataclasses.replace(load_truth("truth_ideal"), method=method)
    assert truth.params.effects == () and truth.sensor.ideal
    pred = StrutModel(truth.physics_params, max_step_s=truth.max_step_s, method=method).simulate(
        run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    be = SimBackend(truth, realtime=False, t0_s=0.0)
    sup = SafetySupervisor()
    sup.set_enabled(True)
    acq = Acquisition(be, sup, from_run(run), current_source="protocol")
    acq.open()
    blocks = []
    while not acq.protocol.done:
        blocks.append(acq.step()[0])
    d = np.concatenate(blocks, axis=1)[:, :run.n]
    assert np.array_equal(d[CH["displacement_m"]], run.displacement_m)
    assert np.array_equal(d[CH["current_a"]], run.current_a)
    for ch, ref in (("p_fluid_pa", pred.p_fluid_pa), ("p_gas_pa", pred.p_gas_pa), ("force_n", pred.force_n)):
        scale = np.max(np.abs(ref))
        assert np.max(np.abs(d[CH[ch]] - ref)) <= 1e-9 * scale, ch


def test_cli_simulate_equals_twin(tmp_path):
    """The same through the `mr-strut simulate` command line on a planned excitation."""
    from mr_strut_model.io_csv import write_columns

    run = paper_campaign()[23]  # sinusoid
    write_columns(tmp_path / "in.csv", {"time_s": run.time_s, "displacement_m": run.displacement_m,
                                        "velocity_m_s": run.velocity_m_s, "current_a": run.current_a})
    env = {**os.environ, "PYTHONPATH": ":".join(SRC_PATHS)}
    r = subprocess.run([sys.executable, "-m", "mr_strut_model.cli", "simulate", str(tmp_path / "in.csv"), "--out",
                        str(tmp_path / "out.csv")], env=env, capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    out = np.genfromtxt(tmp_path / "out.csv", delimiter=",", names=True)
    tw = Twin(load_truth("truth_ideal", ideal_sensor=True).__class__(**{
        **load_truth("truth_ideal").__dict__, "max_step_s": 25e-6}))
    blocks = []
    p = from_run(run)
    while not p.done:
        blocks.append(tw.step(*p.take(10)))
    d = np.concatenate(blocks, axis=1)[:, :run.n]
    assert np.allclose(d[CH["p_fluid_pa"]], out["p_fluid_pa"], rtol=1e-9, atol=1e-6)
    assert np.allclose(d[CH["force_n"]], out["force_n"], rtol=1e-9, atol=1e-6)


# -- protocols, gaps ---------------------------------------------------------------------------
def test_protocols_cover_the_campaign():
    ps = campaign_protocols()
    assert len(ps) == len(paper_campaign()) == 30
    kinds = {p.kind for p in ps}
    assert kinds == {"stationary", "quasi_steady", "step_velocity", "sinusoid", "half_sine", "current_step"}
    p = by_name("half_sine_a25mm_f3_i1")
    x, v, i = p.take(p.n + 20)
    assert np.all(v[-20:] == 0) and np.all(i[-20:] == 0) and p.done
    with pytest.raises(HwConfigError, match="unknown test"):
        by_name("nope")


def test_gap_counter():
    g = GapCounter()
    g.add(np.arange(0, 10))
    g.add(np.arange(10, 20))
    g.add(np.arange(40, 50))
    g.add(np.array([50, 51, 53]))
    assert (g.gaps, g.samples_missing, g.first_index, g.last_index) == (2, 21, 0, 53)


# -- bad input ---------------------------------------------------------------------------------
def test_unknown_backend():
    with pytest.raises(HwConfigError, match="unknown backend 'fpga'"):
        make_backend("fpga")


def test_truth_yaml_wrong_type_and_unknown_parameter(tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("truth:\n  params: identified\n  max_step_s: fast\n")
    with pytest.raises(HwConfigError, match=r"t.yaml: truth: 'max_step_s' = 'fast' is not a number"):
        load_truth(f)
    f.write_text("truth:\n  params: identified\n  parameters: {warp_factor: 3}\n")
    with pytest.raises(HwConfigError, match="unknown parameter 'warp_factor'"):
        load_truth(f)
    f.write_text("truth:\n  effects: [not_an_effect]\n")
    with pytest.raises(HwConfigError, match="unknown effect 'not_an_effect'"):
        load_truth(f)
    f.write_text("truth:\n  method: euler\n")
    with pytest.raises(HwConfigError, match=r"t.yaml: truth.method 'euler' is not one of rk4, ab2"):
        load_truth(f)


def _nidaq_yaml(tmp_path, mutate):
    data = yaml.safe_load((ROOT / "src/mr_strut_hw/config/nidaq.yaml").read_text())
    mutate(data)
    f = tmp_path / "nidaq.yaml"
    f.write_text(yaml.safe_dump(data))
    return f


def test_nidaq_config_missing_channel_and_wrong_type(tmp_path):
    with pytest.raises(HwConfigError, match="ai is missing channel.*p_gas_pa"):
        load_nidaq_config(_nidaq_yaml(tmp_path, lambda d: d["ai"].pop("p_gas_pa")))
    with pytest.raises(HwConfigError, match=r"channel 'force_n'.*'slope' = 'big' is not a number"):
        load_nidaq_config(_nidaq_yaml(tmp_path, lambda d: d["ai"]["force_n"].update(slope="big")))
    with pytest.raises(HwConfigError, match="'volts' must be a list of two numbers"):
        load_nidaq_config(_nidaq_yaml(tmp_path, lambda d: d["ao"]["current_cmd_a"].update(volts=5)))


def test_nidaq_scaling_and_driver_import_only_when_opened():
    cfg = load_nidaq_config("nidaq.yaml")
    be = NidaqBackend(cfg)  # constructing needs no driver
    volts = np.array([[0.0, 1.0], [5.0, 10.0], [1.0, 2.0], [-2.0, 4.0], [3.0, 0.0]])
    si = cfg.scale_inputs(volts)
    assert np.allclose(si["p_fluid_pa"], [10.5e6, 21e6]) and np.allclose(si["displacement_m"], [0.030, 0.037])
    assert np.allclose(si["force_n"], [-5000.0, 10000.0]) and np.allclose(si["current_a"], [0.9, 0.0])
    out = cfg.output_volts(np.array([0.0, 1.2, 2.39, 5.0]), np.array([0.03, 0.08, -0.03, 0.0]))
    assert np.allclose(out[0], [0.0, 4.0, 2.39 / 0.3, 8.0]), "current demand clipped to the AO range"
    assert np.allclose(out[1], [0.0, 10.0, -10.0, -6.0])
    block = be.assemble(np.vstack([np.full(10, 0.5)] + [np.zeros(10)] * (len(AI_CHANNELS) - 1)), np.array([1.0]),
                        np.array([0.0335]))
    assert block.shape == (len(DAQ_CHANNELS), 10) and np.all(block[CH["sample_index"]] == np.arange(10))
    assert np.allclose(block[CH["displacement_m"]], 0.0335) and np.all(block[CH["current_cmd_a"]] == 1.0)
    try:
        import nidaqmx  # noqa: F401
    except ImportError:
        with pytest.raises(BackendError, match="'nidaqmx' package is not installed"):
            be.open()


def _run(args):
    env = {**os.environ, "PYTHONPATH": ":".join(SRC_PATHS), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_DOMAIN_ID": str(domain_id(29))}
    return subprocess.run([sys.executable, "-m", *args], env=env, capture_output=True, text=True, cwd=ROOT,
                          timeout=120)


def test_nodes_refuse_bad_input_with_one_line(tmp_path):
    bag = tmp_path / "exists"
    bag.mkdir()
    (bag / "keep.txt").write_text("x")
    cases = [
        (["mr_strut_hw.hw_node", "--ros-args", "-p", "backend:=fpga"], "unknown backend 'fpga'"),
        (["mr_strut_hw.hw_node", "--ros-args", "-p", "sample_rate_hz:=fast"], "sample_rate_hz"),
        (["mr_strut_hw.hw_node", "--ros-args", "-p", "i_max_a:=50.0"], "i_max_a"),
        (["mr_strut_hw.hw_node", "--ros-args", "-p", "backend:=nidaq", "-p", "lockstep:=true"],
         "lockstep: only the sim backend"),
        (["mr_strut_hw.recorder_node", "--ros-args", "-p", f"bag_path:={bag}"], "exists already"),
        (["mr_strut_hw.campaign", "--out", str(bag)], "refusing to overwrite"),
        (["mr_strut_hw.campaign", "--out", str(tmp_path / "new"), "--tests", "nope"], "unknown test"),
    ]
    for args, needle in cases:
        r = _run(args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0], (args, r.stderr)
    assert (bag / "keep.txt").read_text() == "x" and sorted(p.name for p in bag.iterdir()) == ["keep.txt"]


# -- campaign fast path ---------------------------------------------------------------------------
def test_campaign_fast_path_bags(tmp_path):
    out = tmp_path / "bags"
    tests = "quasi_steady_v0.1_i1,current_step_v0.1_i0.5_to2"
    r = _run(["mr_strut_hw.campaign", "--out", str(out), "--tests", tests, "--jobs", "1", "--t0", "1.7e9"])
    assert r.returncode == 0, r.stderr
    from mr_strut_model.bagio import read_bag

    for name in tests.split(","):
        meta = yaml.safe_load((out / name / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["version"] == 9
        cd = meta["custom_data"]
        assert cd["test_name"] == name and cd["test_kind"] in ("quasi_steady", "current_step")
        # a packaged truth is named by its file name: the same in every clone (no machine paths)
        assert json.loads(cd["truth"])["source"] == "truth_default.yaml"
        assert "a2i_m2" in json.loads(cd["rig"]) and json.loads(cd["currents_a"])
        with read_bag(out / name) as b:
            fr = b.frames("/strut/daq/frames")
            assert np.all(np.diff(fr["sample_index"]) == 1) and fr["sample_index"][0] == 0
            assert abs(fr["time_s"][0] - 1.7e9) < 1e-6
            proto = by_name(name)
            assert fr["sample_index"].size >= proto.n
            assert np.allclose(fr["x_demand_m"][:proto.n], proto.x_demand_m)
    r2 = _run(["mr_strut_hw.campaign", "--out", str(out), "--tests", tests])
    assert r2.returncode == 2 and "refusing to overwrite" in r2.stderr
    # a test's bag does not depend on which tests the process recorded before it (the sensor noise
    # restarts per test): the same tests in the other order give byte-identical recordings
    out2 = tmp_path / "bags2"
    rev = ",".join(reversed(tests.split(",")))
    r3 = _run(["mr_strut_hw.campaign", "--out", str(out2), "--tests", rev, "--jobs", "1", "--t0", "1.7e9"])
    assert r3.returncode == 0, r3.stderr
    for name in tests.split(","):
        assert (out / name / f"{name}.mcap").read_bytes() == (out2 / name / f"{name}.mcap").read_bytes()


@pytest.mark.full  # regenerates / integrates the whole reference campaign
def test_reference_bags_are_what_make_bags_writes(tmp_path):
    """bags/ is not stale: two of its tests regenerated by the documented command (the batched
    writer, parallel processes) hold exactly the committed recordings' samples."""
    root = Path(__file__).resolve().parents[1]
    tests = ["sinusoid_a25mm_f1_i0", "current_step_v0.1_i0.5_to2"]
    out = tmp_path / "ref"
    r = _run(["mr_strut_hw.campaign", "--reference", "--out", str(out), "--tests", ",".join(tests), "--jobs", "2"])
    assert r.returncode == 0, r.stderr
    from mr_strut_model.bagio import read_bag

    for name in tests:
        # the messages bit for bit (the bag's custom_data names the truth file by its absolute
        # path, which differs between checkouts)
        with read_bag(out / name) as new, read_bag(root / "bags" / name) as ref:
            a, b = new.frames("/strut/daq/frames"), ref.frames("/strut/daq/frames")
            assert a.labels == b.labels and a.n_samples > 1000
            assert np.array_equal(a.data, b.data)
            assert new.message_count == ref.message_count
