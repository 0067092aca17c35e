"""No replay reaches a coil, by any route (over DDS, the shipped nodes as processes): the replay
looks at who subscribes to each topic it publishes, not at the topic's name.

Routes tried: the replay's own `command_topic` pointed at the hw node's (`-p
command_topic:=current/command`); a bag recorded from a hw node whose command topic is
`coil/demand`, replayed beside a live hw node on that topic (with and without the recorded
diagnostics that name the topic); a hw node that starts on the replayed topic while the replay
plays.  Each leaves the live hw node's coil at 0 A with no command taken.  Replayed diagnostics
are renamed, never taken for the live node's."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from command_bags import FROM_BAG, T0_BAG_S
from command_bags import command_bag as _bag

from mr_strut_hw.hw_client import HwClient
from mr_strut_hw.testing import Proc, domain_id, ros_env
from mr_strut_model import frames

pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)



class _Rig:
    """One live hw node (active, sim twin) in its own domain and a client of it."""

    def __init__(self, tmp_path, offset: int, tag: str, *hw_args: str) -> None:
        self.dom = domain_id(offset)
        self.env = ros_env(self.dom)
        self.tmp = tmp_path
        self.tag = tag
        self.hw = Proc.module("mr_strut_hw.hw_node", ["-p", "autostart:=active", *hw_args], self.env,
                              tmp_path / f"hw_{tag}.log")
        self.c = HwClient(self.dom)
        self.reps: list[Proc] = []

    def up(self) -> None:
        self.hw.wait_for("active: current commands accepted")
        self.c.wait(lambda: len(self.c.blocks) > 100, 30, "frames")

    def replay(self, name: str, bag, *extra: str) -> Proc:
        rep = Proc.module("mr_strut_model.replay_node", ["-p", f"bag:={bag}", *extra], self.env,
                          self.tmp / f"rep_{self.tag}_{name}.log")
        self.reps.append(rep)
        return rep

    def mark(self) -> int:
        """Where a period starts: the blocks received so far."""
        with self.c.lock:
            return len(self.c.blocks)

    def coil_since(self, k: int) -> np.ndarray:
        """current_cmd_a of the live twin's samples received since the mark (the replay's own
        frames on daq/frames, dated in the bag's year, left out); only the blocks since then are
        looked at, so the check stays cheap however long the client has been collecting."""
        with self.c.lock:
            blocks = self.c.blocks[k:]
        if not blocks:
            return np.zeros(0)
        b = np.concatenate(blocks, axis=1)
        it, ic = frames.DAQ_CHANNELS.index("time_s"), frames.DAQ_CHANNELS.index("current_cmd_a")
        return b[ic][b[it] > T0_BAG_S + 1e6]

    def commands_taken(self) -> int:
        """The live hw node's commands_received, from a status published after now."""
        n0 = len(self.c.hw_diag())
        self.c.wait(lambda: len(self.c.hw_diag()) > n0, 5, "a hw status")
        live = [d for d in self.c.hw_diag() if d["_name"] == "/strut/mr_strut_hw: acquisition"]
        return int(live[-1]["commands_received"])

    def close(self) -> int:
        self.c.close()
        for r in self.reps:
            r.stop()
        return self.hw.stop()


def _ended(rep: Proc, timeout_s: float = 60.0) -> int:
    try:
        return rep.p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{rep.log.name} did not end:\n{rep.text()[-2000:]}") from None


def test_no_replay_route_reaches_a_live_coil(tmp_path):
    bag_std = tmp_path / "std"
    bag_demand = tmp_path / "demand"
    bag_bare = tmp_path / "bare"
    n = _bag(bag_std, "/strut/current/command")
    _bag(bag_demand, "/strut/coil/demand")
    # DDS discovery of a new process takes 1-2 s: the bag outlasts it, so the match comes while it plays
    _bag(bag_bare, "/strut/coil/demand", diagnostics=False, seconds=3.0)
    std = _Rig(tmp_path, 81, "std")
    demand = _Rig(tmp_path, 82, "demand", "-p", "command_topic:=coil/demand")
    try:
        std.up()
        demand.up()
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64

        seen: list[float] = []
        demand.c.node.create_subscription(Float64, "/strut/replay/current/command", lambda m: seen.append(m.data),
                                          QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        demand.c.wait(lambda: demand.c.node.count_subscribers("/strut/replay/current/command") >= 1, 10, "match")
        t0, t1 = std.mark(), demand.mark()
        # the three routes at once (each rig in its own domain; the two replays beside the
        # coil/demand node do not share a command topic)
        # route 1: the replay's command_topic set to where the hw node listens -> refused
        to_real = std.replay("to_real", bag_std, "-p", "command_topic:=current/command")
        # route 2: the bag names coil/demand as its hw node's command topic: redirected
        named = demand.replay("demand", bag_demand, "-p", "wait_for_subscribers:=1")
        # route 2 without the diagnostics: the topic's name says nothing, its subscriber does
        bare = demand.replay("bare", bag_bare)
        assert _ended(to_real) == 2, to_real.text()[-2000:]
        refused = [ln for ln in to_real.text().splitlines() if "refused:" in ln]
        assert len(refused) == 1 and "/strut/current/command is where hw node /strut/mr_strut_hw takes" in \
            refused[0], to_real.text()[-2000:]
        assert _ended(named) == 0, named.text()[-2000:]
        assert "/strut/coil/demand -> /strut/replay/current/command" in named.text()
        demand.c.wait(lambda: len(seen) == n, 10, "the bag's commands on the replay topic")
        assert _ended(bare) == 2, bare.text()[-2000:]
        assert "refused: /strut/coil/demand is where hw node /strut/mr_strut_hw takes" in bare.text()
        for rig, since in ((std, t0), (demand, t1)):
            coil = rig.coil_since(since)
            assert coil.size > 3000 and np.all(coil == 0.0), f"{rig.tag}: a replayed command reached the coil"
            assert rig.commands_taken() == 0, rig.tag
        # replayed diagnostics are renamed and tagged; the live status is the live node's own
        names = {d["_name"] for d in list(demand.c.diag)}
        assert "replayed /strut/mr_strut_hw: acquisition" in names, names
        replayed = [d for d in list(demand.c.diag) if d["_name"].startswith("replayed ")]
        assert all(d["replayed_from"] == str(bag_demand) and d["_message"].startswith("replayed: ")
                   for d in replayed), replayed[-1]
        assert all(d["state"] != FROM_BAG for d in demand.c.diag if d["_name"] == "/strut/mr_strut_hw: acquisition")
        # the test sees a leak: asked for, the same bag's commands drive the same coil
        t2 = demand.mark()
        rep = demand.replay("real", bag_bare, "-p", "publish_real_commands:=true", "-p", "wait_for_subscribers:=1")
        assert _ended(rep) == 0, rep.text()[-2000:]
        demand.c.wait(lambda: np.any(np.isclose(demand.coil_since(t2), 0.8)), 10, "publish_real_commands at 0.8 A")
    finally:
        codes = [std.close(), demand.close()]
    assert codes == [0, 0]


def test_a_hw_node_appearing_mid_replay_stops_the_replay_before_it_takes_a_command(tmp_path):
    bag = tmp_path / "bare"
    _bag(bag, "/strut/coil/demand", diagnostics=False, seconds=0.3)
    dom = domain_id(83)
    env = ros_env(dom)
    rep = Proc.module("mr_strut_model.replay_node", ["-p", f"bag:={bag}", "-p", "loop:=true", "-p", "rate:=1.0"],
                      env, tmp_path / "rep.log")
    hw = c = None
    try:
        rep.wait_for("replaying")
        c = HwClient(dom)
        c.wait(lambda: c.node.count_publishers("/strut/coil/demand") >= 1, 30, "the replay on the graph")
        hw = Proc.module("mr_strut_hw.hw_node", ["-p", "autostart:=active", "-p", "command_topic:=coil/demand"],
                         env, tmp_path / "hw.log")
        assert _ended(rep, 90) == 2, rep.text()[-2000:]
        assert "refused: /strut/coil/demand is where hw node /strut/mr_strut_hw takes" in rep.text()
        hw.wait_for("active: current commands accepted")

        def live() -> np.ndarray:  # the twin's samples (the bag's own frames are dated 2025)
            s = c.samples()
            return s.get("current_cmd_a", np.empty(0))[s.get("time_s", np.empty(0)) > T0_BAG_S + 1e6]

        c.wait(lambda: live().size > 2000, 30, "the live twin's frames")
        assert np.all(live() == 0.0)
        n0 = len(c.hw_diag())
        c.wait(lambda: len(c.hw_diag()) > n0, 5, "a hw status")
        assert c.hw_diag()[-1]["commands_received"] == "0"
    finally:
        if c is not None:
            c.close()
        rep.stop()
        rc = hw.stop() if hw is not None else 0
    assert rc == 0
