"""Multi-process over DDS: the twin at 10 kHz in real time while recorders write bags.

One hw_node run of 10 s feeds two recorder processes: one stopped with SIGINT after the run
(the bag must hold every sample: zero gaps), one sent SIGTERM mid-run (its bag must still be
complete and readable up to that point).  The bags are read with rosbags and, independently,
with the mcap + mcap-ros2-support libraries.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from mr_strut_hw.hw_client import HwClient
from mr_strut_hw.testing import Proc, domain_id, ros_env

# Separate processes over DDS on a 2-core machine: discovery and scheduling jitter can starve a
# run; a timing miss is retried, a wrong result fails every attempt.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=2)

RUN_S = 10.0


def _rosbags_frames(path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    idx = []
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = [c for c in r.connections if c.topic == "/strut/daq/frames"]
        for conn, _t, raw in r.messages(connections=conns):
            m = r.deserialize(raw, conn.msgtype)
            c, n = m.layout.dim[0].size, m.layout.dim[1].size
            labels = m.layout.dim[0].label.split(":", 1)[1].split(",")
            idx.append(np.asarray(m.data).reshape(c, n)[labels.index("sample_index")])
    return np.concatenate(idx)


def _mcap_frames(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(path.glob("*.mcap"))
    assert len(files) == 1
    idx = []
    with open(files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages(topics=["/strut/daq/frames"]):
            assert channel.message_encoding == "cdr"
            labels = msg.layout.dim[0].label.split(":", 1)[1].split(",")
            n = msg.layout.dim[1].size
            idx.append(np.asarray(msg.data).reshape(len(labels), n)[labels.index("sample_index")])
    return np.concatenate(idx)


@pytest.mark.full  # 20-30 s of real time at 10 kHz; make test records a campaign test over DDS
def test_record_10khz_realtime_zero_gaps_and_sigterm(tmp_path):
    dom = domain_id(3)
    env = ros_env(dom)
    full, cut = tmp_path / "full", tmp_path / "cut"
    info = json.dumps({"test_kind": "hold", "excitation": "hold at 0 mm"})
    rec_a = Proc.module("mr_strut_hw.recorder_node", ["-p", f"bag_path:={full}", "-p", f"custom_data_json:='{info}'"],
                        env, tmp_path / "rec_full.log")
    rec_b = Proc.module("mr_strut_hw.recorder_node", ["-p", f"bag_path:={cut}",
                                                      "-p", "topics:=['/strut/daq/frames']"], env,
                        tmp_path / "rec_cut.log")
    hw = Proc.module("mr_strut_hw.hw_node", [], env, tmp_path / "hw.log")
    c = HwClient(dom, frames=False)
    try:
        for p in (rec_a, rec_b):
            p.wait_for("recording")
        hw.wait_for("ready")
        c.wait_services()
        c.wait_matched("/strut/daq/frames", publishers=1, subscribers=2)
        time.sleep(3.0)  # endpoints matched pairwise, not only present in the graph (slow on a loaded PC)
        assert c.transition("configure")
        t0 = time.monotonic()

        def produced(n):  # samples the twin has produced, from its 1 Hz diagnostics
            return lambda: any(int(d["samples"]) >= n for d in c.hw_diag())

        c.wait(produced(RUN_S / 2 * 1e4), 3 * RUN_S, "half the run")
        assert rec_b.stop(signal.SIGTERM) == 0, rec_b.text()[-2000:]
        c.wait(produced(RUN_S * 1e4), 3 * RUN_S, "the whole run")
        elapsed = time.monotonic() - t0
        assert c.transition("cleanup")
        print(f"twin: {RUN_S:g} s of samples in {elapsed:.2f} s wall")
        c.wait(lambda: any(d["state"] == "unconfigured" for d in c.hw_diag()), 5, "cleanup in diagnostics")
        diag = [d for d in c.hw_diag() if d["state"] == "inactive"]
        time.sleep(0.5)
    finally:
        c.close()
        rc_hw = hw.stop()
        rc_a = rec_a.stop()
        rec_b.stop()
    assert rc_hw == 0 and rc_a == 0, (hw.text()[-2000:], rec_a.text()[-2000:])
    assert diag and all(d["samples_lost"] == "0" for d in diag)

    from mr_strut_model.bagio import read_bag

    meta = yaml.safe_load((full / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["custom_data"]["test_kind"] == "hold" and meta["custom_data"]["excitation"] == "hold at 0 mm"
    gaps = json.loads(meta["custom_data"]["sample_index_gaps"])["/strut/daq/frames"]
    assert gaps["gaps"] == 0 and gaps["samples_missing"] == 0 and gaps["first_index"] == 0, gaps

    for bag, least_s, most_s in ((full, RUN_S, RUN_S + 2.0), (cut, RUN_S / 2, RUN_S / 2 + 2.0)):
        with read_bag(bag) as b:
            fr = b.frames("/strut/daq/frames")
            idx = fr["sample_index"]
        assert idx[0] == 0, f"{bag.name}: recording starts at sample 0"
        assert np.all(np.diff(idx) == 1), f"{bag.name}: every sample, in order"
        assert least_s * 1e4 <= idx.size <= most_s * 1e4, f"{bag.name}: {idx.size} samples"
        assert np.array_equal(_rosbags_frames(bag), idx)
        assert np.array_equal(_mcap_frames(bag), idx)
    assert "bag closed" in rec_b.text()


def test_campaign_over_dds_records_a_test(tmp_path):
    """`campaign --ros`: recorder_node and hw_node as processes, the node activated through its
    lifecycle services once the recorder is matched; the bag holds the whole test, no gaps, the
    schedule from the activation on, and the test description."""
    from mr_strut_hw.protocols import by_name
    from mr_strut_model.bagio import read_bag

    name = "current_step_v0.1_i0.5_to2"
    env = ros_env(domain_id(9))
    out = tmp_path / "ros"
    r = subprocess.run([sys.executable, "-m", "mr_strut_hw.campaign", "--ros", "--out", str(out), "--tests", name],
                       env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    proto = by_name(name)
    with read_bag(out / name) as b:
        fr = b.frames("/strut/daq/frames")
        cd = b.custom_data
    idx, cur = fr["sample_index"], fr["current_cmd_a"]
    assert idx[0] == 0 and np.all(np.diff(idx) == 1)
    k = int(np.argmax(cur > 0))  # activation: the planned 0.5 A from the first sample
    assert idx.size - k >= proto.n
    np.testing.assert_array_equal(fr["x_demand_m"][k:k + proto.n], proto.x_demand_m)
    np.testing.assert_array_equal(cur[k:k + proto.n], proto.current_a)
    assert cd["test_name"] == name and "--ros" in cd["generator"] and json.loads(cd["currents_a"]) == [0.5, 2.0]


def test_recorder_refuses_bad_topic_names_warns_of_unpublished_ones_and_says_when_it_started_late(tmp_path, capfd):
    """`topics: ["/strut/daq frames"]` is no topic name: one line, exit 2, no bag.  A typo
    (`/strut/daq/frame`) beside the real topic is warned about as soon as the recorder sees the
    other nodes, naming the published one; and a recorder started after the hw node began
    acquiring says, in its summary and the bag's custom_data, that the first samples are missing."""
    import importlib

    main = importlib.import_module("mr_strut_hw.recorder_node").main
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        capfd.readouterr()
        bad = tmp_path / "bad"
        assert main(["recorder_node", "--ros-args", "-p", f"bag_path:={bad}", "-p",
                     'topics:=["/strut/daq frames"]']) == 2
        err = capfd.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "'/strut/daq frames' is not a valid topic name" in err[0], err
        assert not bad.exists() and not (tmp_path / "bad.partial").exists()
    finally:
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
    dom = domain_id(54)
    env = ros_env(dom)
    hw = Proc.module("mr_strut_hw.hw_node", ["-p", "autostart:=inactive"], env, tmp_path / "hw.log")
    c = HwClient(dom)
    bag = tmp_path / "late"
    rec = None
    try:
        hw.wait_for("configured: acquiring")
        c.wait(lambda: len(c.blocks) > 50, 60, "frames")
        rec = Proc.module("mr_strut_hw.recorder_node", ["-p", f"bag_path:={bag}", "-p",
                                                       "topics:=[/strut/daq/frames, /strut/daq/frame]"],
                          env, tmp_path / "rec.log")
        rec.wait_for("/strut/daq/frame: no one publishes it", 60)
        assert "(published: /strut/daq/frames - a typo?)" in rec.text()
        c.wait(lambda: c.node.count_subscribers("/strut/daq/frames") >= 2, 30, "the recorder subscribed")
        rec.wait_for("recording 2 topics")
        n0 = len(c.blocks)
        c.wait(lambda: len(c.blocks) > n0 + 200, 60, "frames while recording")
    finally:
        rc = rec.stop() if rec is not None else 0
        c.close()
        hw.stop()
    log = rec.text()
    assert rc == 0, log[-2000:]
    assert "samples of the acquisition (from index 0) are not in the bag: it started late" in log, log[-2000:]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    gaps = json.loads(meta["custom_data"]["sample_index_gaps"])["/strut/daq/frames"]
    assert gaps["first_index"] > 0 and gaps["missing_at_start"] == gaps["first_index"], gaps
