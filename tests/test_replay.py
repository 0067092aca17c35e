"""Bag replay: the plan (offset, rate) ROS-free, and a replayed bag through the observer node
reproducing the offline prediction of that bag (one code path)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_live_common import Recorder, domain_id, module_proc, ros_env, wait_graph

from mr_strut_model import bagio, excitation, frames
from mr_strut_model.params import load_parameter_set
from mr_strut_model.replay import ReplayPlan
from mr_strut_model.strut import StrutModel
from mr_strut_model.workbench.identify import simulate_run
from mr_strut_model.workbench.loading import load_campaign

# Separate processes over DDS on a 2-core machine: discovery and scheduling jitter can starve a
# run; a timing miss is retried, a wrong result fails every attempt.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)

T0 = 1.75e9
TOPIC = "/strut/daq/frames"


def make_bag(path, seconds: float = 0.3):
    ps = load_parameter_set("identified").copy(tau_y_1a_pa=38e3)   # "truth" differs from the observer's model
    run = excitation.constant_velocity(0.1, 0.5, stroke_m=0.02)
    n = min(run.n, int(seconds * 1e4))
    pr = StrutModel(ps).simulate(run.time_s[:n], run.displacement_m[:n], run.velocity_m_s[:n], run.current_a[:n])
    rng = np.random.default_rng(4)
    x_lvdt = run.displacement_m[:n] + 5e-6 * rng.standard_normal(n)  # a real LVDT's noise
    data = np.vstack([run.time_s[:n] + T0, np.arange(n), x_lvdt, run.velocity_m_s[:n],
                      run.current_a[:n], run.current_a[:n], pr.p_fluid_pa + 3e3 * rng.standard_normal(n),
                      pr.p_gas_pa + 3e3 * rng.standard_normal(n), pr.force_n, x_lvdt])
    with bagio.BagWriter(path, {"test_kind": "quasi_steady"}) as w:
        w.add_topic(TOPIC, bagio.FLOAT64_MULTIARRAY)
        for k in range(0, n, 10):
            dims, flat = frames.pack(frames.DAQ_CHANNELS, data[:, k:k + 10])
            w.write(TOPIC, int(round(data[0, k + 9] * 1e9)), bagio.encode_float64_multiarray(dims, flat))
    return data


def test_replay_plan_offset_and_rate(tmp_path):
    make_bag(tmp_path / "bag")
    plan = ReplayPlan(tmp_path / "bag")
    assert len(plan) == 300 and plan.duration_s == pytest.approx(0.299, abs=1e-6)
    assert plan.due_s(plan.messages[-1], 2.0) == pytest.approx(plan.duration_s / 2)
    assert plan.due_s(plan.messages[-1], 0.0) == 0.0
    late = ReplayPlan(tmp_path / "bag", [TOPIC], start_offset_s=0.1)
    assert len(late) in (199, 200)  # float rounding of the stamps at the boundary
    with pytest.raises(bagio.BagError, match="no topic /nope"):
        ReplayPlan(tmp_path / "bag", ["/nope"])
    with pytest.raises(bagio.BagError, match="no messages"):
        ReplayPlan(tmp_path / "bag", start_offset_s=5.0)


def test_replayed_bag_through_observer_matches_offline_prediction(tmp_path):
    data = make_bag(tmp_path / "bag")
    # offline: the bag loaded and predicted the way mr-strut validate does it (loader, the
    # model-input fusion of the noisy displacement, the kernel over the whole record)
    (run,) = load_campaign([tmp_path / "bag"])
    offline = simulate_run(load_parameter_set("identified"), run)
    assert run.n == data.shape[1] and np.array_equal(run.time_s, data[0] - data[0, 0])  # the loader starts at 0
    # the fusion matters here: raw x (5 um noise) would move the prediction by ~10 kPa
    raw = StrutModel(load_parameter_set("identified")).simulate(run.time_s, run.displacement_m, run.velocity_m_s,
                                                                 run.current_a)
    assert np.std(raw.p_fluid_pa - offline.p_fluid_pa) > 1e3
    offset = 31
    env = ros_env(offset)
    rec = Recorder(domain_id(offset), {"model/frames": "frames", "/clock": "clock"})
    obs = module_proc("mr_strut_model.observer_node", ["-p", "params:=identified"], env, tmp_path / "obs.log")
    rep = None
    try:
        obs.wait_for("observer ready")
        # the prediction must not go out before this test's subscription has matched it
        wait_graph(rec, ["mr_strut_observer"], {}, published={"/strut/model/frames": 1})
        rep = module_proc("mr_strut_model.replay_node", ["-p", f"bag:={tmp_path / 'bag'}", "-p", "rate:=2.0",
                                                        "-p", "wait_for_subscribers:=1"], env, tmp_path / "rep.log")
        rep.p.wait(60)
        assert rep.p.returncode == 0, rep.text()[-2000:]
        t_end = time.monotonic() + 10
        while rec.frames("model/frames").shape[-1] < data.shape[1] and time.monotonic() < t_end:
            time.sleep(0.05)
    finally:
        code = obs.stop()
        if rep is not None:
            rep.stop()
        rec.close()
    assert code == 0, obs.text()[-2000:]
    model = rec.frames("model/frames")
    assert model.shape[1] == data.shape[1], f"{model.shape[1]} of {data.shape[1]} samples came back"
    lab = frames.MODEL_CHANNELS
    assert np.array_equal(model[lab.index("sample_index")], data[1])
    for ch, ref in (("p_fluid_model_pa", offline.p_fluid_pa), ("p_gas_model_pa", offline.p_gas_pa),
                    ("force_model_n", offline.force_n)):
        err = np.max(np.abs(model[lab.index(ch)] - ref))
        assert err <= 1e-9 * np.max(np.abs(ref)), f"{ch}: {err}"
    resid = model[lab.index("p_fluid_resid_pa")]
    assert np.allclose(resid, run.p_fluid_pa - offline.p_fluid_pa, atol=1e-6)
    # /clock carried the bag time
    _, clock = rec.values("/clock")
    assert clock.size > 10 and clock[0] >= data[0, 0] - 1e-6 and clock[-1] <= data[0, -1] + 1e-6
    assert np.all(np.diff(clock) > 0)
