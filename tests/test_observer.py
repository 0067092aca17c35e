"""The observer, ROS-free: one code path with offline simulation, the EKF, bad frames, config."""

from __future__ import annotations

import numpy as np
import pytest

from mr_strut_model import excitation, frames
from mr_strut_model.inputs import fuse
from mr_strut_model.observer import Observer, ObserverConfig
from mr_strut_model.params import ConfigError, load_parameter_set
from mr_strut_model.strut import StrutModel

T0 = 1.7e9  # absolute time stamps as the DAQ writes them


def _daq_block(run, pred, rng, noise_pa=5e3):
    n = run.n
    return np.vstack([run.time_s + T0, np.arange(n), run.displacement_m, run.velocity_m_s, run.current_a,
                      run.current_a, pred.p_fluid_pa + noise_pa * rng.standard_normal(n),
                      pred.p_gas_pa + noise_pa * rng.standard_normal(n), pred.force_n, run.displacement_m])


@pytest.fixture(scope="module")
def case():
    ps = load_parameter_set("identified")
    run = excitation.constant_velocity(0.1, 0.5, current_step=(0.25, 1.0))
    truth = StrutModel(ps).simulate(run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    data = _daq_block(run, truth, np.random.default_rng(1))
    return ps, run, truth, data


def _feed(obs, data, n=10):
    ms, ss = [], []
    for k in range(0, data.shape[1], n):
        out = obs.process_message(*frames.pack(frames.DAQ_CHANNELS, data[:, k:k + n]))
        assert out is not None
        ms.append(out.model)
        ss.append(out.state)
    ms.append(obs.finish_record())  # the samples waiting for the model input's look-ahead
    return np.hstack(ms), np.hstack(ss)


def test_prediction_is_the_offline_simulation(case):
    """Frames of 10 (and of 7) samples give the one-shot offline prediction: the workbench's
    model input (inputs.fuse) and StrutModel.simulate over the whole record."""
    ps, run, _, data = case
    offline = StrutModel(ps).simulate(data[0], fuse(data[0], data[2], data[3]), data[3], data[4])
    for n in (10, 7):
        model, _ = _feed(Observer(ps), data, n)
        assert model.shape[1] == run.n
        assert np.array_equal(model[1], data[1])              # aligned sample for sample
        for row, ref in ((2, offline.p_fluid_pa), (3, offline.p_gas_pa), (4, offline.force_n)):
            assert np.max(np.abs(model[row] - ref)) <= 1e-9 * np.max(np.abs(ref))
        assert np.allclose(model[5], data[6] - model[2])      # residual = measured - model


def test_backlog_processed_as_one_batch_equals_frame_by_frame(case):
    """A node that fell behind runs its queued frames in one call: same prediction and state,
    bad frames inside the batch still dropped on their own."""
    ps, run, _, data = case
    model1, state1 = _feed(Observer(ps), data)
    obs = Observer(ps)
    msgs = [frames.pack(frames.DAQ_CHANNELS, data[:, k:k + 10]) for k in range(0, run.n, 10)]
    bad_labels = tuple(lab.replace("p_gas_pa", "p_gas_psi") for lab in frames.DAQ_CHANNELS)
    msgs.insert(3, frames.pack(bad_labels, data[:, :10]))
    msgs.insert(5, frames.pack(frames.DAQ_CHANNELS, data[:, 10:20]))           # a repeat: out of order
    outs = [obs.process_messages(msgs[k:k + 37]) for k in range(0, len(msgs), 37)]
    model = np.hstack([o.model for o in outs] + [obs.finish_record()])
    state = np.hstack([o.state for o in outs])
    assert obs.counts["bad_frames"] == 2 and obs.counts["out_of_order"] == 1
    assert obs.counts["frames"] == -(-run.n // 10)
    assert np.array_equal(model[1], model1[1])
    assert np.max(np.abs(model - model1)) <= 1e-9 * np.max(np.abs(model1))
    assert np.max(np.abs(state - state1)) <= 1e-6 * np.max(np.abs(state1))


def test_ekf_estimates_unmeasured_states(case):
    ps, run, truth, data = case
    _, state = _feed(Observer(ps), data)
    lab = frames.STATE_CHANNELS
    sel = (run.time_s > 0.08) & (run.time_s < 0.45)
    tau_err = state[lab.index("tau_y_pa")][sel] - truth.tau_y_pa[sel]
    q_err = state[lab.index("q_m3_s")][sel] - truth.q_m3_s[sel]
    assert np.sqrt(np.mean(tau_err ** 2)) < 0.03 * np.mean(truth.tau_y_pa[sel])
    assert np.sqrt(np.mean(q_err ** 2)) < 0.03 * np.max(truth.q_m3_s)
    # after the 0.5 -> 1 A step the estimate follows the lagged yield stress within ~10 ms
    k = np.searchsorted(run.time_s, 0.27)
    assert state[lab.index("tau_y_pa")][k] == pytest.approx(truth.tau_y_pa[k], rel=0.05)


def test_ekf_corrects_a_wrong_start_and_a_wrong_model(case):
    """Started from the 'initial' set (tau_y 16 kPa at 1 A instead of 43) the EKF still finds tau_y."""
    _, run, truth, data = case
    obs = Observer(load_parameter_set("initial"))
    model, state = _feed(obs, data)
    sel = (run.time_s > 0.1) & (run.time_s < 0.45)
    tau = state[frames.STATE_CHANNELS.index("tau_y_pa")][sel]
    open_loop = load_parameter_set("initial").tau_ss_pa(1.0)
    assert abs(np.mean(tau - truth.tau_y_pa[sel])) < 0.25 * abs(open_loop - 43e3)
    fit = obs.fit.fit_percent()
    assert set(fit) == {"p_fluid", "p_gas", "force"} and fit["p_fluid"] < 90.0


def test_bad_frames_are_rejected_and_counted(case):
    ps, _, _, data = case
    obs = Observer(ps)
    good = data[:, :10]
    assert obs.process_message(*frames.pack(frames.DAQ_CHANNELS, good)) is not None
    # wrong labels (missing p_gas_pa)
    labels = tuple(lab if lab != "p_gas_pa" else "p_gas_bar" for lab in frames.DAQ_CHANNELS)
    assert obs.process_message(*frames.pack(labels, data[:, 10:20])) is None
    assert "p_gas_pa" in obs.last_error
    # wrong layout
    dims, flat = frames.pack(frames.DAQ_CHANNELS, data[:, 10:20])
    assert obs.process_message([dims[0]], flat) is None
    assert obs.process_message(dims, flat[:-3]) is None
    # out of order: the same frame again, then an older one
    assert obs.process_message(*frames.pack(frames.DAQ_CHANNELS, good)) is None
    assert obs.counts["out_of_order"] == 1
    # NaN samples dropped, the rest used; a gap in the index counted
    blk = data[:, 30:40].copy()
    blk[2, 3] = np.nan
    out = obs.process_message(*frames.pack(frames.DAQ_CHANNELS, blk))
    assert out is not None and out.state.shape[1] == 9 and obs.waiting_samples == 19
    assert obs.counts["nan_samples"] == 1 and obs.counts["lost_samples"] == 20
    assert obs.counts["bad_frames"] == 4
    # NaN in a measured pressure only: no EKF update there, prediction still finite
    blk = data[:, 40:50].copy()
    blk[6, :] = np.nan
    out = obs.process_message(*frames.pack(frames.DAQ_CHANNELS, blk))
    assert out is not None and np.all(np.isfinite(out.state[2]))
    model = obs.finish_record()  # the 29 good samples, predicted at the record's end
    assert model.shape[1] == 29 and obs.waiting_samples == 0
    assert np.array_equal(model[1], np.concatenate([data[1, :10], data[1, 30:33], data[1, 34:50]]))
    assert np.all(np.isfinite(model[2])) and np.all(np.isnan(model[5, -10:])) and np.all(np.isfinite(model[5, :-10]))


def test_effects_and_parameters_from_yaml(tmp_path):
    cfg_file = tmp_path / "observer.yaml"
    cfg_file.write_text("params: identified\neffects: [minor_loss]\ncurrent_source: measured\n")
    cfg = ObserverConfig.from_yaml(cfg_file)
    obs = Observer.from_config(cfg)
    assert obs.ps.effects == ("minor_loss",)
    base = Observer(load_parameter_set("identified"))
    run = excitation.constant_velocity(0.4, 0.0, stroke_m=0.02)
    blk = _daq_block(run, StrutModel(base.ps).simulate(run.time_s, run.displacement_m, run.velocity_m_s,
                                                       run.current_a), np.random.default_rng(0), 0.0)
    m1, _ = _feed(obs, blk)
    m0, _ = _feed(base, blk)
    assert np.max(m1[2] - m0[2]) > 1e4      # the switched-on effect changes the live prediction
    for text, msg in (("effects: [warp_drive]\n", "warp_drive"), ("sigma_p_gas_pa: -1\n", "sigma_p_gas_pa"),
                      ("current_source: guess\n", "current_source"), ("bogus: 1\n", "bogus")):
        cfg_file.write_text(text)
        with pytest.raises(ConfigError, match=msg):
            ObserverConfig.from_yaml(cfg_file).parameter_set()
