"""Bags without daq/frames: a run from the standard topics (joint_states, pressure/fluid,
pressure/gas, current/command), as a recorder that does not know the DAQ blocks keeps them."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from mr_strut_model.bagio import FLOAT64, FLUID_PRESSURE, JOINT_STATE, BagWriter
from mr_strut_model.cli import main
from mr_strut_model.workbench.diagnose import load_runs
from mr_strut_model.workbench.loading import WorkbenchError

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
T0_NS = 1_767_225_600_000_000_000
P_ATM_PA = 101325.0  # what the hw node adds to gauge Pa: FluidPressure is absolute
FS_HZ = 2000.0
N = 600


def _signals():
    t = np.arange(N) / FS_HZ
    x = 0.005 + 0.01 * (1.0 - np.cos(2.0 * np.pi * 2.0 * t))
    v = 0.01 * 2.0 * np.pi * 2.0 * np.sin(2.0 * np.pi * 2.0 * t)
    p_fluid = 1.2e6 + 4.0e7 * v + 3.0e6 * x        # gauge Pa
    p_gas = 1.0e6 + 2.0e7 * x
    force = 1.1e-3 * (p_fluid - p_gas) + 8e-4 * p_gas
    return t, x, v, p_fluid, p_gas, force


def _header(t_ns: int):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9,
                                                                          nanosec=t_ns % 10**9), frame_id="strut")


def _write(path, *, topics=("joint_states", "pressure/fluid", "pressure/gas", "current/command"),
           joints=("strut",), pressure_shift_ns: int = 0, with_velocity: bool = True, empty: str = "") -> dict:
    """The signals as the hw node publishes them, one message per sample; the current command
    comes first just before sample 10 (0.5 A) and steps to 1.5 A just before sample 200."""
    t, x, v, pf, pg, f = _signals()
    stamps = T0_NS + np.round(t * 1e9).astype(np.int64)
    recv = stamps + 300_000  # the recorder receives 0.3 ms after the DAQ sample time
    with BagWriter(path, {"test_kind": "sinusoid"}) as w:
        for name, typ in (("joint_states", JOINT_STATE), ("pressure/fluid", FLUID_PRESSURE),
                          ("pressure/gas", FLUID_PRESSURE), ("current/command", FLOAT64)):
            if name in topics:
                w.add_topic("/strut/" + name, typ, qos="reliable" if typ == FLOAT64 else "sensor_data")
        if "current/command" in topics:
            w.write("/strut/current/command", int(recv[10]) - 100_000, T["std_msgs/msg/Float64"](data=0.5))
            w.write("/strut/current/command", int(recv[200]) - 100_000, T["std_msgs/msg/Float64"](data=1.5))
        for k in range(N):
            s, r = int(stamps[k]), int(recv[k])
            if "joint_states" in topics:
                js = T["sensor_msgs/msg/JointState"](
                    header=_header(s), name=list(joints), position=np.full(len(joints), x[k]),
                    velocity=np.full(len(joints), v[k]) if with_velocity else np.zeros(0),
                    effort=np.full(len(joints), f[k]))
                w.write("/strut/joint_states", r, js)
            for name, val in (("pressure/fluid", pf[k]), ("pressure/gas", pg[k])):
                if name in topics and name != empty:
                    w.write("/strut/" + name, r, T["sensor_msgs/msg/FluidPressure"](
                        header=_header(s + pressure_shift_ns), fluid_pressure=val + P_ATM_PA, variance=0.0))
    return {"t": t, "x": x, "v": v, "p_fluid": pf, "p_gas": pg, "force": f}


def test_a_bag_of_standard_topics_reads_as_the_run_it_holds(tmp_path):
    truth = _write(tmp_path / "std")
    (run,) = load_runs([str(tmp_path / "std")], raw_displacement=True)
    np.testing.assert_allclose(run.time_s, truth["t"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(run.displacement_m, truth["x"])
    np.testing.assert_array_equal(run.velocity_m_s, truth["v"])
    np.testing.assert_array_equal(run.force_n, truth["force"])
    # absolute Pa in the messages, gauge Pa in the run: exact to the round-off of +- 1 atm
    np.testing.assert_allclose(run.p_fluid_pa, truth["p_fluid"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(run.p_gas_pa, truth["p_gas"], rtol=0, atol=1e-8)
    # the command held from its receive time: 0 A (fail-safe) until the first, 0.5 A, then 1.5 A
    k = np.arange(N)
    np.testing.assert_array_equal(run.current_a, np.where(k >= 200, 1.5, np.where(k >= 10, 0.5, 0.0)))
    assert run.meta["current_from_command"] is True
    assert run.kind == "sinusoid"


def test_inspect_says_where_the_workbench_takes_the_run_from(tmp_path, capsys):
    _write(tmp_path / "std")
    _write(tmp_path / "nogas", topics=("joint_states", "pressure/fluid", "current/command"))
    assert main(["inspect", str(tmp_path / "std")]) == 0
    assert ("workbench run: from the standard topics /strut/joint_states, /strut/pressure/fluid, "
            "/strut/pressure/gas, /strut/current/command (no daq/frames)") in capsys.readouterr().out
    assert main(["inspect", str(tmp_path / "nogas")]) == 0  # inspecting it is fine; it says why no run
    assert "workbench run: none: no daq/frames topic, and no pressure/gas topic" in capsys.readouterr().out


def test_pressures_on_other_stamps_are_interpolated_in_time(tmp_path):
    shift_ns = 250_000  # the pressure messages stamped half a sample after the joint states
    truth = _write(tmp_path / "shifted", pressure_shift_ns=shift_ns)
    (run,) = load_runs([str(tmp_path / "shifted")], raw_displacement=True)
    # the first joint state comes before the pressures start: dropped, not extrapolated
    assert run.time_s.size == N - 1
    tp = truth["t"] + shift_ns * 1e-9
    expect = np.interp(truth["t"][1:], tp, truth["p_fluid"])
    np.testing.assert_allclose(run.p_fluid_pa, expect, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(run.displacement_m, truth["x"][1:])


def test_without_velocity_it_is_estimated(tmp_path):
    truth = _write(tmp_path / "novel", with_velocity=False)
    (run,) = load_runs([str(tmp_path / "novel")], raw_displacement=True)
    assert run.meta["velocity_estimated"] is True
    inner = slice(20, -20)
    err = np.max(np.abs(run.velocity_m_s[inner] - truth["v"][inner]))
    assert err < 0.02 * np.max(np.abs(truth["v"])), err


@pytest.mark.parametrize("kwargs, needle", [
    ({"topics": ("joint_states", "pressure/fluid", "current/command")},
     "no daq/frames topic, and no pressure/gas topic"),
    ({"topics": ("joint_states", "pressure/fluid", "pressure/gas")}, "no current/command topic"),
    ({"joints": ("left", "right")}, "/strut/joint_states: no joint named 'strut' among left, right"),
    ({"empty": "pressure/gas"}, "/strut/pressure/gas holds 0 messages"),
])
def test_what_cannot_make_a_run_is_refused_in_one_line(tmp_path, capsys, kwargs, needle):
    path = tmp_path / "bad"
    _write(path, **kwargs)
    with pytest.raises(WorkbenchError) as exc:
        load_runs([str(path)], raw_displacement=True)
    msg = str(exc.value)
    assert needle in msg and str(path) in msg and "\n" not in msg
    assert main(["validate", str(path)]) == 2
    assert needle in capsys.readouterr().err
