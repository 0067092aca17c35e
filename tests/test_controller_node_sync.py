"""controller_node's wait_for_state, driven in-process through its real message callbacks.

With wait_for_state a frame is answered only once the observer's state for that sample is in
(the lockstep closed loop is deterministic because of it), but an observer that has gone silent
is never waited for: the frame is then answered at once with the safe current.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from mr_strut_model import frames

rclpy = pytest.importorskip("rclpy")

from mr_strut_hw.testing import domain_id  # noqa: E402
from mr_strut_model.node_common import block_msg  # noqa: E402

SAFE_A = 0.3
PASSIVE_A = 1.2


@pytest.fixture
def node(tmp_path):
    from rclpy.context import Context

    from mr_strut_controller.controller_node import ControllerNode

    values = {"mode": "passive", "passive_current_a": PASSIVE_A, "safe_current_a": SAFE_A, "wait_for_state": True,
              "stale_timeout_s": 0.2, "rate_limit_a_per_s": 1e6}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id(31), args=["--ros-args", *[a for k, v in values.items()
                                                                for a in ("-p", f"{k}:={str(v).lower()}")]])
    n = ControllerNode(context=ctx)
    sent: list[tuple[float, bool]] = []  # (sample time answered, answered with the safe current)
    n._publish = lambda out, t_s, *rest: sent.append((t_s, bool(out.safe)))
    yield n, sent
    n.destroy_node()
    rclpy.shutdown(context=ctx)


def _frame(t_s: float, index: int):
    block = np.zeros((len(frames.DAQ_CHANNELS), 1))
    block[frames.DAQ_CHANNELS.index("time_s"), 0] = t_s
    block[frames.DAQ_CHANNELS.index("sample_index"), 0] = index
    block[frames.DAQ_CHANNELS.index("p_fluid_pa"), 0] = 2e6
    block[frames.DAQ_CHANNELS.index("p_gas_pa"), 0] = 1e6
    return block_msg(frames.DAQ_CHANNELS, block)


def _state(t_s: float):
    block = np.zeros((len(frames.STATE_CHANNELS), 1))
    block[:, 0] = 1e5
    block[frames.STATE_CHANNELS.index("time_s"), 0] = t_s
    return block_msg(frames.STATE_CHANNELS, block)


def test_frame_waits_for_its_state_but_not_for_a_dead_observer(node):
    n, sent = node
    n._on_state(_state(0.0))
    n._on_frame(_frame(0.001, 10))
    assert sent == []                      # the state for t = 1 ms is not in yet
    n._on_state(_state(0.0005))
    assert sent == []                      # still older than the frame
    n._on_state(_state(0.001))
    assert sent == [(0.001, False)]        # answered, with the matching state
    n._on_frame(_frame(0.002, 20))
    n._on_frame(_frame(0.003, 30))         # a newer frame replaces the waiting one
    n._on_state(_state(0.003))
    assert sent == [(0.001, False), (0.003, False)]
    time.sleep(0.3)                        # the observer goes silent beyond stale_timeout_s
    n._on_frame(_frame(0.004, 40))
    assert sent[-1] == (0.004, True)
    assert n.ctl.i_last_a == pytest.approx(SAFE_A)
