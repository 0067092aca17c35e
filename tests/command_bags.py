"""A recorder-style bag of a strut at rest with its current commands, for the replay tests
(tests/test_replay_guard.py, tests/test_rig_robustness.py)."""

from __future__ import annotations

import numpy as np

from mr_strut_model import bagio, frames

FROM_BAG = "recorded-state"  # the bag's hw status says this; a live node never does
T0_BAG_S = 1.75e9  # the bags' samples are dated from here (2025); a live twin's are today's


def command_bag(path, command_topic: str, current_a: float = 0.8, seconds: float = 0.5,
                diagnostics: bool = True) -> int:
    """A recorder-style bag of a hw node whose commands came on ``command_topic``: daq/frames,
    the commands at ``current_a`` (1 kHz each) and, if asked, its 1 Hz /diagnostics naming that
    topic (as the hw node's status does).  Returns the number of commands."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    n = int(seconds * 1000)
    t0 = T0_BAG_S
    cmd = serialize_message(Float64(data=current_a))
    st = DiagnosticStatus(name="/strut/mr_strut_hw: acquisition", hardware_id="mr_strut_hw/sim",
                          message="active, 10000 Hz",
                          values=[KeyValue(key="state", value=FROM_BAG), KeyValue(key="current_demand_a",
                                                                                  value=f"{current_a:.4f}"),
                                  KeyValue(key="command_topic", value=command_topic)])
    diag = serialize_message(DiagnosticArray(status=[st]))
    with bagio.BagWriter(path, {"test_kind": "stationary"}) as w:
        w.add_topic("/strut/daq/frames", bagio.FLOAT64_MULTIARRAY)
        w.add_topic(command_topic, bagio.FLOAT64)
        if diagnostics:
            w.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
        for k in range(n):
            block = np.zeros((len(frames.DAQ_CHANNELS), 10))
            block[frames.DAQ_CHANNELS.index("time_s")] = t0 + (10 * k + np.arange(10)) * 1e-4
            block[frames.DAQ_CHANNELS.index("sample_index")] = 10 * k + np.arange(10)
            block[frames.DAQ_CHANNELS.index("current_cmd_a")] = current_a
            dims, flat = frames.pack(frames.DAQ_CHANNELS, block)
            t_ns = int(round((t0 + (10 * k + 9) * 1e-4) * 1e9))
            w.write("/strut/daq/frames", t_ns, bagio.encode_float64_multiarray(dims, flat))
            w.write(command_topic, t_ns + 1000, cmd)
            if diagnostics and k % 100 == 0:
                w.write("/diagnostics", t_ns + 2000, diag)
    return n
