"""Bag I/O: real rosbag2 fixtures, the writer (rosbags + mcap readers), crashes, fast decoders."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from mr_strut_model import frames
from mr_strut_model.bagio import (
    FLOAT64,
    FLOAT64_MULTIARRAY,
    FLUID_PRESSURE,
    JOINT_STATE,
    BagError,
    BagWriter,
    decode_float64,
    decode_float64_multiarray,
    decode_fluid_pressure,
    decode_joint_state,
    encode_float64_multiarray,
    frame_series,
    read_bag,
    recover_bag,
)
from mr_strut_model.inspect_data import format_inspection, inspect_path
from mr_strut_model.io_csv import DataError

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "rosbag2"  # real ros2 bag output, see its README
SRC = Path(__file__).resolve().parents[1] / "src" / "mr_strut_model"
needs_fixtures = pytest.mark.skipif(not FIXTURES.is_dir(), reason=f"rosbag2 fixtures not found at {FIXTURES}")

# bag directories with metadata.yaml that must read (wrong_rmw_test is refused, see below)
META_BAGS = [
    "rosbag2_tests/resources/sqlite3/cdr_test",
    "rosbag2_tests/resources/mcap/cdr_test",
    "rosbag2_tests/resources/sqlite3/bag_with_topics_and_service_events",
    "rosbag2_tests/resources/mcap/bag_with_topics_and_service_events",
    "rosbag2_py/test/resources/sqlite3/talker",
    "rosbag2_py/test/resources/mcap/talker",
    "rosbag2_py/test/resources/sqlite3/wbag",
    "rosbag2_py/test/resources/mcap/wbag",
    "rosbag2_py/test/resources/sqlite3/convert_a",
    "rosbag2_py/test/resources/mcap/convert_a",
    "rosbag2_py/test/resources/sqlite3/convert_b",
    "rosbag2_py/test/resources/mcap/convert_b",
    "ros2bag/test/resources/empty_bag",
]
# metadata.yaml QoS differs from the storage's: rosbags' DirectoryReader yields nothing for them
QOS_QUIRK_BAGS = {
    "rosbag2_py/test/resources/sqlite3/talker", "rosbag2_py/test/resources/mcap/talker",
    "rosbag2_py/test/resources/sqlite3/convert_a", "rosbag2_py/test/resources/mcap/convert_a",
    "rosbag2_py/test/resources/sqlite3/convert_b", "ros2bag/test/resources/empty_bag",
}
REINDEX_BAGS = [
    "rosbag2_py/test/resources/sqlite3/reindex_test_bags/multiple_files",
    "rosbag2_py/test/resources/mcap/reindex_test_bags/multiple_files",
]
WRONG_FORMAT_BAGS = [
    "rosbag2_tests/resources/sqlite3/wrong_rmw_test",
    "rosbag2_tests/resources/mcap/wrong_rmw_test",
]

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
T0_NS = 1_765_000_000 * 1_000_000_000
N_SAMPLES = 10
C_DAQ = len(frames.DAQ_CHANNELS)


def _metadata_counts(bag_dir: Path) -> tuple[dict[str, int], int, int]:
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts: dict[str, int] = {}
    for entry in info["topics_with_message_count"]:
        name = entry["topic_metadata"]["name"]
        counts[name] = counts.get(name, 0) + int(entry["message_count"])
    return counts, int(info["message_count"]), int(info["version"])


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text, text
    return text


# --------------------------------------------------------------------------------------------
# real rosbag2 fixtures
# --------------------------------------------------------------------------------------------


@needs_fixtures
@pytest.mark.parametrize("rel", META_BAGS)
def test_fixture_bag_counts_match_metadata(rel: str) -> None:
    bag_dir = FIXTURES / rel
    declared, total, version = _metadata_counts(bag_dir)
    bag = read_bag(bag_dir)
    assert bag.layout == "directory"
    assert bag.version == version
    assert bag.storage == ("mcap" if "/mcap/" in rel else "sqlite3")
    assert {name: t.count for name, t in bag.topics.items()} == declared
    assert {name: t.metadata_count for name, t in bag.topics.items()} == declared
    assert bag.message_count == total
    seen: dict[str, int] = {}
    stamps = []
    for m in bag.messages():
        seen[m.topic] = seen.get(m.topic, 0) + 1
        stamps.append(m.timestamp_ns)
        assert isinstance(m.data, bytes) and m.data[:2] in (b"\x00\x01", b"\x00\x00")
    assert seen == {k: v for k, v in declared.items() if v}
    assert stamps == sorted(stamps)  # split bags are merged in time order
    if total:
        assert bag.start_time_ns == stamps[0] and bag.end_time_ns == stamps[-1]
        assert bag.duration_ns == stamps[-1] - stamps[0]
    else:
        assert bag.start_time_ns is None and bag.duration_ns == 0
    quirk = any("rosbags' DirectoryReader" in n for n in bag.notes)
    assert quirk == (rel in QOS_QUIRK_BAGS), bag.notes


@needs_fixtures
@pytest.mark.parametrize("rel", sorted(QOS_QUIRK_BAGS - {"ros2bag/test/resources/empty_bag"}))
def test_qos_quirk_bags_read_where_rosbags_directory_reader_yields_nothing(rel: str) -> None:
    """The fallback is needed: rosbags' own directory reader finds no messages in these."""
    bag_dir = FIXTURES / rel
    with Reader(bag_dir) as reader:
        by_rosbags = sum(1 for _ in reader.messages())
    declared, total, _ = _metadata_counts(bag_dir)
    assert by_rosbags < total
    assert sum(1 for _ in read_bag(bag_dir).messages()) == total


@needs_fixtures
@pytest.mark.parametrize("rel", META_BAGS + REINDEX_BAGS)
def test_fixture_messages_deserialize(rel: str) -> None:
    """Every message whose type is known (bag definition or ROS 2 Jazzy) deserializes."""
    bag = read_bag(FIXTURES / rel)
    known = {t.name for t in bag.topics.values() if t.msgtype in bag.typestore.fielddefs}
    n = 0
    for topic in known:
        for _, msg in bag.decoded(topic):
            assert msg.__msgtype__ == bag.topics[topic].msgtype
            n += 1
    assert n == sum(bag.topics[t].count for t in known)
    if rel.endswith("talker"):
        texts = [m.data for _, m in bag.decoded("/topic")]
        assert texts[0] == "Hello, world! 0" and len(texts) == 10
        logs = [m.msg for _, m in bag.decoded("/rosout")]
        assert logs[0] == "Publishing: 'Hello, world! 0'"
    if rel.endswith("mcap/bag_with_topics_and_service_events"):
        # the stored definition is the .srv text; the _Event type is synthesised from it
        events = [m for _, m in bag.decoded("/test_service1/_service_event")]
        assert len(events) == 4 and {e.info.event_type for e in events} <= {0, 1, 2, 3}


@needs_fixtures
@pytest.mark.parametrize("rel", REINDEX_BAGS)
def test_split_bag_without_metadata_is_reindexed(rel: str) -> None:
    bag = read_bag(FIXTURES / rel)
    assert bag.layout == "reindexed" and bag.version is None
    assert [f.name for f in bag.files] == [f"multiple_files_{i}.{'mcap' if 'mcap' in rel else 'db3'}"
                                           for i in range(3)]
    per_file = []
    for f in bag.files:
        with Reader(f) as r:
            per_file.append(r.message_count)
    assert bag.topics["/chatter"].count == sum(per_file) == 3177
    assert bag.topics["/chatter"].metadata_count is None
    assert sum(1 for _ in bag.messages()) == 3177


@needs_fixtures
@pytest.mark.parametrize("rel", ["rosbag2_py/test/resources/mcap/talker/talker.mcap",
                                 "rosbag2_py/test/resources/sqlite3/talker/talker.db3",
                                 "rosbag2_py/test/resources/mcap/talker/metadata.yaml"])
def test_bare_storage_file_and_metadata_path(rel: str) -> None:
    bag = read_bag(FIXTURES / rel)
    assert bag.topics["/topic"].count == 10 and bag.topics["/rosout"].count == 10
    assert bag.message_count == 20


@needs_fixtures
def test_chunk_index_reader_matches_rosbags_on_every_mcap_fixture() -> None:
    """bagio walks finished MCAP chunks itself (about twice rosbags' speed): same messages,
    same order, same bytes as rosbags' McapReader."""
    files = [f for f in sorted(FIXTURES.rglob("*.mcap")) if "wrong_rmw_test" not in str(f)]
    assert len(files) >= 12
    for f in files:
        bag = read_bag(f)
        assert bag._files[0].chunks, f  # the fast path is the one exercised
        ours = [(m.timestamp_ns, m.topic, m.data) for m in bag.messages()]
        with Reader(f) as reader:
            ref = [(t, c.topic, bytes(d)) for c, t, d in reader.messages()]
        assert ours == ref, f
        if ref:
            assert bag.start_time_ns == min(r[0] for r in ref) and bag.end_time_ns == max(r[0] for r in ref)


@needs_fixtures
@pytest.mark.parametrize("rel", WRONG_FORMAT_BAGS)
def test_wrong_serialization_format_is_refused_in_one_line(rel: str) -> None:
    with pytest.raises(BagError) as err:
        read_bag(FIXTURES / rel)
    text = _one_line(err.value)
    assert str(FIXTURES / rel / "metadata.yaml") in text
    assert "'wrong_format'" in text and "cdr" in text
    with pytest.raises(BagError, match="wrong_format"):
        inspect_path(FIXTURES / rel)


@needs_fixtures
def test_wrong_format_bare_mcap_refused() -> None:
    f = FIXTURES / "rosbag2_tests/resources/mcap/wrong_rmw_test/wrong_rmw_test_0.mcap"
    with pytest.raises(BagError) as err:
        read_bag(f)
    assert str(f) in _one_line(err.value) and "wrong_format" in str(err.value)


@needs_fixtures
def test_empty_bag_and_empty_dir() -> None:
    bag = read_bag(FIXTURES / "ros2bag/test/resources/empty_bag")
    assert bag.message_count == 0 and set(bag.topics) == {"/parameter_events", "/rosout"}
    assert list(bag.messages()) == []
    info = inspect_path(FIXTURES / "ros2bag/test/resources/empty_bag")
    assert info["message_count"] == 0 and info["duration_s"] == 0
    assert "0 messages" in format_inspection(info)
    with pytest.raises(BagError) as err:
        read_bag(FIXTURES / "rosbag2_tests/resources/empty_dir")
    assert "no metadata.yaml" in _one_line(err.value)


@needs_fixtures
@pytest.mark.parametrize("rel", META_BAGS + REINDEX_BAGS)
def test_inspect_every_fixture(rel: str) -> None:
    info = inspect_path(FIXTURES / rel)
    assert info["kind"] == "bag"
    bag = read_bag(FIXTURES / rel)
    assert {t["name"]: t["count"] for t in info["topics"]} == {n: t.count for n, t in bag.topics.items()}
    if (FIXTURES / rel / "metadata.yaml").exists():
        declared, total, _ = _metadata_counts(FIXTURES / rel)
        assert {t["name"]: t["metadata_count"] for t in info["topics"]} == declared
        assert info["message_count"] == total
    for t in info["topics"]:
        if t["count"] > 1 and t["last_time_ns"] > t["first_time_ns"]:
            expect = (t["count"] - 1) * 1e9 / (t["last_time_ns"] - t["first_time_ns"])
            assert t["rate_hz"] == pytest.approx(expect)
    text = format_inspection(info)
    assert str(FIXTURES / rel) in text and all(t["name"] in text for t in info["topics"])
    json.dumps(info)  # JSON-ready


@needs_fixtures
def test_sqlite3_write_ahead_log_is_merged(tmp_path: Path) -> None:
    """A sqlite3 bag whose recorder died with data still in the WAL: rosbags opens the database
    immutable (ignoring the log); bagio reads a checkpointed copy and leaves the bag untouched."""
    import shutil
    import sqlite3

    bag_dir = tmp_path / "talker"
    shutil.copytree(FIXTURES / "rosbag2_py/test/resources/sqlite3/talker", bag_dir)
    for f in [bag_dir, *bag_dir.iterdir()]:
        f.chmod(0o755 if f.is_dir() else 0o644)
    con = sqlite3.connect(bag_dir / "talker.db3")
    try:
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA wal_autocheckpoint=0")
        topic_id, stamp, data = con.execute("SELECT topic_id, timestamp, data FROM messages "
                                            "ORDER BY timestamp DESC LIMIT 1").fetchone()
        con.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", (topic_id, stamp + 1, data))
        con.commit()
        wal = bag_dir / "talker.db3-wal"
        before = wal.read_bytes()
        assert before  # the new row lives only in the log while this connection is open
        with Reader(bag_dir / "talker.db3") as reader:
            assert reader.message_count == 20  # rosbags misses it
        with read_bag(bag_dir) as bag:
            assert bag.message_count == 21 and sum(1 for _ in bag.messages()) == 21
            assert any("write-ahead log" in n for n in bag.notes)
            assert any("/topic 10 vs 11" in n or "/rosout 10 vs 11" in n for n in bag.notes)
        assert wal.read_bytes() == before
    finally:
        con.close()


# --------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("content, fragment", [
    ("", "metadata file is empty"),
    ("   \n", "metadata file is empty"),
    ("rosbag2_bagfile_information: [unclosed\n", "invalid YAML"),
    ("just a string\n", "not rosbag2 metadata"),
    ("rosbag2_bagfile_information:\n  version: 9\n", "lacks key"),
    ("rosbag2_bagfile_information:\n  version: 11\n  storage_identifier: mcap\n  relative_file_paths: [x.mcap]\n",
     "version 11 is not supported"),
    ("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  relative_file_paths: [gone.mcap]\n"
     "  topics_with_message_count: []\n  message_count: 0\n", "gone.mcap"),
])
def test_bad_metadata_one_line(tmp_path: Path, content: str, fragment: str) -> None:
    bag_dir = tmp_path / "bag"
    bag_dir.mkdir()
    (bag_dir / "metadata.yaml").write_text(content)
    with pytest.raises(BagError) as err:
        read_bag(bag_dir)
    text = _one_line(err.value)
    assert fragment in text and str(bag_dir / "metadata.yaml") in text
    assert isinstance(err.value, DataError)  # the CLI's exit-2 class


def test_missing_path_and_non_bag(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        read_bag(tmp_path / "nothing")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        read_bag(tmp_path / "notes.txt")
    (tmp_path / "garbage.mcap").write_bytes(b"this is not mcap at all")
    with pytest.raises(BagError) as err:
        read_bag(tmp_path / "garbage.mcap")
    assert "garbage.mcap" in _one_line(err.value)
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(BagError, match="empty"):
        read_bag(tmp_path / "empty.mcap")


def test_cli_inspect_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mr_strut_model.cli import main

    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "metadata.yaml").write_text("")
    assert main(["inspect", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "metadata file is empty" in err


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------


def _header(t_ns: int, frame_id: str = "strut") -> object:
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
                                    frame_id=frame_id)


def _daq_block(k: int, rng: np.random.Generator) -> np.ndarray:
    blk = rng.standard_normal((C_DAQ, N_SAMPLES))
    blk[0] = (T0_NS / 1e9) + (k * N_SAMPLES + np.arange(N_SAMPLES)) * 1e-4
    blk[1] = k * N_SAMPLES + np.arange(N_SAMPLES)
    return blk


def _write_rig_bag(path: Path, n_frames: int, custom: dict[str, str]) -> dict[str, list]:
    """A small rig bag: frames, joint states, both pressures and the current command."""
    rng = np.random.default_rng(7)
    written: dict[str, list] = {"frames": [], "position": [], "p_fluid": [], "current": []}
    with BagWriter(path, custom) as w:
        w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY, qos="reliable")
        w.add_topic("/strut/joint_states", JOINT_STATE, qos="sensor_data")
        w.add_topic("/strut/pressure/fluid", FLUID_PRESSURE, qos="sensor_data")
        w.add_topic("/strut/pressure/gas", FLUID_PRESSURE, qos="sensor_data")
        w.add_topic("/strut/current/command", FLOAT64, qos="reliable")
        for k in range(n_frames):
            t_ns = T0_NS + k * 1_000_000
            blk = _daq_block(k, rng)
            dims, flat = frames.pack(frames.DAQ_CHANNELS, blk)
            w.write("/strut/daq/frames", t_ns, encode_float64_multiarray(dims, flat))
            written["frames"].append(blk)
            x = float(blk[2, -1])
            w.write("/strut/joint_states", t_ns, T["sensor_msgs/msg/JointState"](
                header=_header(t_ns), name=["strut"], position=np.array([x]), velocity=np.array([-x]),
                effort=np.array([1e4 * x])))
            written["position"].append(x)
            p = 1.0e6 + 10.0 * k
            w.write("/strut/pressure/fluid", t_ns, T["sensor_msgs/msg/FluidPressure"](
                header=_header(t_ns), fluid_pressure=p, variance=4.0))
            w.write("/strut/pressure/gas", t_ns, bytes(TS.serialize_cdr(T["sensor_msgs/msg/FluidPressure"](
                header=_header(t_ns, "gas"), fluid_pressure=p / 2, variance=0.0), FLUID_PRESSURE)))
            written["p_fluid"].append(p)
            w.write("/strut/current/command", t_ns, T["std_msgs/msg/Float64"](data=0.5 + 1e-3 * k))
            written["current"].append(0.5 + 1e-3 * k)
    return written


CUSTOM = {"test_kind": "sinusoid", "excitation": json.dumps({"amplitude_m": 0.01, "frequency_hz": 3.0}),
          "current_a": "1.5", "rig_config": "piston_area_m2: 0.0045\nrod_area_m2: 0.0012\n"}


def test_writer_round_trip_rosbags_and_mcap(tmp_path: Path) -> None:
    target = tmp_path / "run_001"
    written = _write_rig_bag(target, 300, CUSTOM)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_001"]  # no .partial left
    assert sorted(p.name for p in target.iterdir()) == ["metadata.yaml", "run_001.mcap"]

    info = yaml.safe_load((target / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["custom_data"] == CUSTOM
    assert info["message_count"] == 5 * 300

    # rosbags directory reader (the path ros2 bag play users take: metadata + storage agree)
    with Reader(target) as reader:
        counts: dict[str, int] = {}
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == "/strut/daq/frames":
                TS.deserialize_cdr(raw, conn.msgtype)
        assert counts == {t: 300 for t in ("/strut/daq/frames", "/strut/joint_states", "/strut/pressure/fluid",
                                           "/strut/pressure/gas", "/strut/current/command")}
        qos = {c.topic: c.ext.offered_qos_profiles[0].reliability.name for c in reader.connections}
        assert qos["/strut/daq/frames"] == "RELIABLE" and qos["/strut/joint_states"] == "BEST_EFFORT"

    # independently: the mcap library with the mcap_ros2 decoder
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with (target / "run_001.mcap").open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 1500
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["custom_data"] == CUSTOM
        k = 0
        for _, _channel, message, decoded in reader.iter_decoded_messages(topics=["/strut/daq/frames"]):
            block = frames.unpack([(d.label, d.size, d.stride) for d in decoded.layout.dim],
                                  np.asarray(decoded.data), frames.DAQ_CHANNELS)
            np.testing.assert_array_equal(block.data, written["frames"][k])
            assert message.log_time == T0_NS + k * 1_000_000
            k += 1
        assert k == 300
        js = [d for *_, d in reader.iter_decoded_messages(topics=["/strut/joint_states"])]
        assert js[5].name == ["strut"] and js[5].position[0] == written["position"][5]

    # and our own reader, through the fast decoders
    bag = read_bag(target)
    assert bag.version == 9 and bag.custom_data == CUSTOM and bag.notes == []
    arrays = bag.load_arrays()
    fr = frame_series(arrays["/strut/daq/frames"], expected=frames.DAQ_CHANNELS)
    np.testing.assert_array_equal(fr["sample_index"], np.arange(3000))
    np.testing.assert_array_equal(fr.data, np.concatenate(written["frames"], axis=1))
    assert fr.sample_index_gaps()["missing_samples"] == 0
    js_b = arrays["/strut/joint_states"]
    assert js_b.names == ("strut",)
    np.testing.assert_array_equal(js_b.position_m[:, 0], written["position"])
    np.testing.assert_array_equal(js_b.stamp_ns, T0_NS + np.arange(300) * 1_000_000)
    np.testing.assert_array_equal(arrays["/strut/pressure/fluid"].fluid_pressure_pa, written["p_fluid"])
    np.testing.assert_array_equal(arrays["/strut/pressure/gas"].fluid_pressure_pa, np.asarray(written["p_fluid"]) / 2)
    np.testing.assert_array_equal(arrays["/strut/current/command"].value, written["current"])
    np.testing.assert_array_equal(arrays["/strut/current/command"].timestamps_ns, js_b.stamp_ns)


def _mcap_records(path: Path) -> dict[str, object]:
    """What an MCAP file holds, record by record, as the mcap library reads it (the header's
    library and the chunk CRCs left out: they name the writer, or are optional)."""
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        st = summary.statistics
        return {
            "profile": reader.get_header().profile,
            "schemas": {k: (v.name, v.encoding, v.data) for k, v in summary.schemas.items()},
            "channels": {k: (v.topic, v.schema_id, v.message_encoding, v.metadata)
                         for k, v in summary.channels.items()},
            "statistics": (st.message_count, st.schema_count, st.channel_count, st.metadata_count, st.chunk_count,
                           st.message_start_time, st.message_end_time, dict(st.channel_message_counts)),
            "chunks": [(c.message_start_time, c.message_end_time, c.uncompressed_size, c.compression)
                       for c in summary.chunk_indexes],
            "metadata": [(m.name, {k: yaml.safe_load(v) for k, v in m.metadata.items()})
                         for m in reader.iter_metadata()],
            "messages": [(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
                         for _, _, m in reader.iter_messages(log_time_order=False)],
        }


def test_writer_gives_the_records_of_rosbags_own_writer(tmp_path: Path) -> None:
    """The bag writer writes MCAP and metadata.yaml itself (chunks closed on request, libyaml
    instead of ruamel); for the same topics and messages its bag is record for record what
    rosbags' own Writer gives: schemas, channels with their QoS text, messages, 1 MiB chunk
    boundaries, statistics, the rosbag2 metadata record and metadata.yaml (but ros_distro)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    from mr_strut_model.bagio import qos_profiles

    topics = [("/strut/daq/frames", FLOAT64_MULTIARRAY, "reliable"),
              ("/strut/joint_states", JOINT_STATE, "sensor_data"), ("/strut/current/command", FLOAT64, None)]
    C = len(frames.DAQ_CHANNELS)
    frame_ts = [T0_NS + k * 1_000_000 for k in range(2500)]  # ~2.2 MB of frames: three chunks
    frame_data = [encode_float64_multiarray(*frames.pack(frames.DAQ_CHANNELS, np.full((C, 10), float(k))))
                  for k in range(len(frame_ts))]
    js = [TS.serialize_cdr(T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=k), frame_id=""),
        name=["strut"], position=np.array([k * 1e-4]), velocity=np.array([0.1]), effort=np.empty(0)), JOINT_STATE)
          for k in range(len(frame_ts))]
    cur = [TS.serialize_cdr(T["std_msgs/msg/Float64"](data=k / 10), FLOAT64) for k in range(len(frame_ts))]
    custom = {"test_kind": "quasi_steady", "truth": json.dumps({"k_minor": 2.5, "effects": ["minor_loss"]})}

    ref = Writer(tmp_path / "rosbags" / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    ref.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    ref.open()
    conns = [ref.add_connection(name, msgtype, typestore=TS, offered_qos_profiles=qos_profiles(q))
             for name, msgtype, q in topics]
    for k, t in enumerate(frame_ts):  # interleaved, as a recorder sees them
        ref.write(conns[0], t, frame_data[k])
        ref.write(conns[1], t, js[k])
        if k % 10 == 0:
            ref.write(conns[2], t, cur[k])
    for key, value in custom.items():
        ref.set_custom_data(key, value)
    ref.close()

    with BagWriter(tmp_path / "ours" / "bag", custom, flush_interval_s=1e9) as w:
        for name, msgtype, q in topics:
            w.add_topic(name, msgtype, qos=q)
        for k0 in range(0, len(frame_ts), 50):  # batches of one topic, then single writes
            for k in range(k0, k0 + 50):
                if k < 1000:
                    w.write(topics[0][0], frame_ts[k], frame_data[k])
                else:
                    w.write_many(topics[0][0], frame_ts[k:k + 1], frame_data[k:k + 1])
                w.write(topics[1][0], frame_ts[k], js[k])
                if k % 10 == 0:
                    w.write(topics[2][0], frame_ts[k], cur[k])

    theirs, ours = (_mcap_records(tmp_path / name / "bag" / "bag.mcap") for name in ("rosbags", "ours"))
    from mcap.stream_reader import StreamReader

    layouts = []  # the file's records in order; every chunk CRC ours writes is checked
    for name in ("rosbags", "ours"):
        with (tmp_path / name / "bag" / "bag.mcap").open("rb") as fh:
            layouts.append([type(r).__name__ for r in StreamReader(fh, emit_chunks=True, validate_crcs=True).records])
    assert layouts[0] == layouts[1]
    assert len(theirs["chunks"]) >= 3  # type: ignore[arg-type]
    for key in theirs:
        if key != "metadata":
            assert ours[key] == theirs[key], key
    (name_t, meta_t), = theirs["metadata"]  # type: ignore[misc]
    (name_o, meta_o), = ours["metadata"]  # type: ignore[misc]
    assert name_o == name_t == "rosbag2"
    assert meta_t["serialized_metadata"].pop("ros_distro") == "rosbags"
    assert meta_o["serialized_metadata"].pop("ros_distro") == "jazzy"
    assert meta_o == meta_t
    info_t, info_o = (yaml.safe_load((tmp_path / name / "bag" / "metadata.yaml").read_text())
                      for name in ("rosbags", "ours"))
    info_t["rosbag2_bagfile_information"].pop("ros_distro")
    info_o["rosbag2_bagfile_information"].pop("ros_distro")
    assert info_o == info_t
    assert info_o["rosbag2_bagfile_information"]["custom_data"] == custom


def test_writer_batches_give_the_same_file_as_single_writes(tmp_path: Path) -> None:
    """write_many is a faster write, nothing else: the MCAP file (chunk boundaries included)
    is byte for byte what one write per message gives, also across a time-based flush."""
    C = len(frames.DAQ_CHANNELS)
    ts = [T0_NS + k * 1_000_000 for k in range(3000)]
    data = [encode_float64_multiarray(*frames.pack(frames.DAQ_CHANNELS, np.full((C, 10), float(k))))
            for k in range(len(ts))]
    for name, batch in (("single", 1), ("batched", 700)):
        with BagWriter(tmp_path / name / "bag", {"a": "b"}, flush_interval_s=1e9) as w:
            w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY)
            for k in range(0, len(ts), batch):
                w.write_many("/strut/daq/frames", ts[k:k + batch], data[k:k + batch])
                if k + batch == 1400:
                    w.flush()  # a chunk closed early, as the flush interval does
    single, batched = ((tmp_path / name / "bag" / "bag.mcap").read_bytes() for name in ("single", "batched"))
    assert single == batched
    chunk_ends = [end for _, end, _, _ in _mcap_records(tmp_path / "single" / "bag" / "bag.mcap")["chunks"]]  # type: ignore
    assert T0_NS + 1399 * 1_000_000 in chunk_ends and len(chunk_ends) >= 3  # the flush, and two 1 MiB chunks


def test_writer_refuses_existing_paths(tmp_path: Path) -> None:
    target = tmp_path / "bag"
    target.mkdir()
    (target / "keep.txt").write_text("precious")
    with pytest.raises(BagError, match="never overwritten"):
        BagWriter(target, {})
    assert (target / "keep.txt").read_text() == "precious"
    other = tmp_path / "other"
    w = BagWriter(other, {})
    with pytest.raises(BagError, match="another recording"):
        BagWriter(other, {})  # other.partial is taken by the running writer
    w.add_topic("/x", FLOAT64)
    w.write("/x", 1, T["std_msgs/msg/Float64"](data=1.0))
    w.close()
    with pytest.raises(BagError, match="never overwritten"):
        BagWriter(other, {})
    assert read_bag(other).message_count == 1


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="str values"):
        BagWriter(tmp_path / "a", {"current_a": 1.5})  # type: ignore[dict-item]
    assert not (tmp_path / "a.partial").exists()
    w = BagWriter(tmp_path / "b", {})
    w.add_topic("/x", FLOAT64)
    with pytest.raises(BagError, match="added twice"):
        w.add_topic("/x", FLOAT64)
    with pytest.raises(BagError, match="unknown message type"):
        w.add_topic("/y", "my_msgs/msg/Thing")
    with pytest.raises(BagError, match="not added"):
        w.write("/z", 0, b"\x00\x01\x00\x00")
    with pytest.raises(BagError, match="takes std_msgs/msg/Float64"):
        w.write("/x", 0, T["std_msgs/msg/String"](data="no"))
    with pytest.raises(BagError, match="not CDR"):
        w.write("/x", 0, b"junk")
    with pytest.raises(BagError, match="timestamp_ns"):
        w.write("/x", -5, T["std_msgs/msg/Float64"](data=1.0))
    w.add_topic("/custom", "my_msgs/msg/Thing", msgdef="float64 force_n\nstring label\n")
    w.write("/custom", 3, w._typestore.types["my_msgs/msg/Thing"](force_n=2.5, label="a"))
    w.set_custom_data("note", "late entry")
    w.close()
    w.close()  # idempotent
    with pytest.raises(BagError, match="closed"):
        w.write("/x", 0, T["std_msgs/msg/Float64"](data=1.0))
    bag = read_bag(tmp_path / "b")
    assert bag.custom_data == {"note": "late entry"}
    (_, thing), = bag.decoded("/custom")  # the custom type travels in the bag's definitions
    assert thing.force_n == 2.5 and thing.label == "a"


def test_abort_discards(tmp_path: Path) -> None:
    w = BagWriter(tmp_path / "gone", {})
    w.add_topic("/x", FLOAT64)
    w.abort()
    assert list(tmp_path.iterdir()) == []


def test_file_and_message_compressed_bags_read(tmp_path: Path) -> None:
    """Bags compressed the rosbag2 way (whole file / per message) read back."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    for mode in (CompressionMode.FILE, CompressionMode.MESSAGE):
        path2 = tmp_path / mode.name.lower()
        w = Writer(path2, version=9, storage_plugin=StoragePlugin.MCAP)
        w.set_compression(mode, CompressionFormat.ZSTD)
        w.open()
        c = w.add_connection("/v", FLOAT64, typestore=TS)
        for i in range(50):
            w.write(c, 10 + i, TS.serialize_cdr(T["std_msgs/msg/Float64"](data=float(i)), FLOAT64))
        w.close()
        with read_bag(path2) as bag:
            assert bag.compression_mode == mode.name.lower()
            np.testing.assert_array_equal(bag.float64("/v").value, np.arange(50.0))


# --------------------------------------------------------------------------------------------
# crashes
# --------------------------------------------------------------------------------------------

_CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from mr_strut_model import frames
from mr_strut_model.bagio import BagWriter, encode_float64_multiarray, FLOAT64_MULTIARRAY
target, mode = sys.argv[2], sys.argv[3]
w = BagWriter(target, {"test_kind": "crash_test", "mode": mode}, flush_interval_s=0.05)
if mode == "term":
    w.close_on_signals()
w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY)
C, N = len(frames.DAQ_CHANNELS), 10
k = 0
reported = -1
try:
    while True:
        blk = np.zeros((C, N))
        blk[1] = np.arange(k * N, k * N + N)
        dims, flat = frames.pack(frames.DAQ_CHANNELS, blk)
        w.write("/strut/daq/frames", 1_000_000_000 + k * 1_000_000, encode_float64_multiarray(dims, flat))
        k += 1
        if w.flushed_message_count != reported:
            reported = w.flushed_message_count
            print("flushed", reported, flush=True)
        if k % 20 == 0:
            time.sleep(0.001)
finally:
    print("total", w.message_count, flush=True)
"""


def _start_child(tmp_path: Path, target: Path, mode: str) -> subprocess.Popen[bytes]:
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    return subprocess.Popen([sys.executable, str(script), str(SRC), str(target), mode],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _read_until_flushed(proc: subprocess.Popen[bytes], at_least: int, timeout_s: float = 60.0) -> int:
    """Read the child's 'flushed N' lines until N >= at_least; returns that N."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    buf = b""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.5)
        if not ready:
            if proc.poll() is not None:
                break
            continue
        chunk = os.read(proc.stdout.fileno(), 65536)
        if not chunk:
            break
        buf += chunk
        *lines, buf = buf.split(b"\n")
        for line in lines:
            parts = line.split()
            if parts[:1] == [b"flushed"] and int(parts[1]) >= at_least:
                return int(parts[1])
    proc.kill()
    err = proc.stderr.read().decode() if proc.stderr else ""
    raise AssertionError(f"child did not flush {at_least} messages: {err}")


def test_sigkill_leaves_readable_partial_and_recovers(tmp_path: Path) -> None:
    target = tmp_path / "killed"
    proc = _start_child(tmp_path, target, "kill")
    flushed = _read_until_flushed(proc, 2000)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not target.exists()  # never a half bag at the target path
    partial = tmp_path / "killed.partial"
    assert partial.is_dir() and (partial / "recording.json").exists()

    bag = read_bag(partial)
    assert bag.layout == "partial"
    assert bag.custom_data == {"test_kind": "crash_test", "mode": "kill"}
    n = bag.topics["/strut/daq/frames"].count
    assert n >= flushed  # everything reported flushed survived
    fr = bag.frames("/strut/daq/frames")
    np.testing.assert_array_equal(fr["sample_index"], np.arange(n * N_SAMPLES))  # no hole, no garbage
    assert any("interrupted" in note for note in bag.notes)
    info = inspect_path(partial)
    assert info["frames"][0]["missing_samples"] == 0 and info["layout"] == "partial"

    out = recover_bag(partial)
    assert out == target
    with Reader(target) as reader:
        assert reader.message_count == n
    rec = read_bag(target)
    assert rec.custom_data["test_kind"] == "crash_test" and rec.custom_data["recovered_from"] == str(partial)
    assert rec.version == 9 and rec.topics["/strut/daq/frames"].count == n
    assert partial.exists()  # recovery never destroys the original unless asked


def test_sigterm_closes_a_complete_bag(tmp_path: Path) -> None:
    target = tmp_path / "terminated"
    proc = _start_child(tmp_path, target, "term")
    _read_until_flushed(proc, 1000)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err.decode()
    total = int(out.split(b"total")[-1].split()[0])
    assert not (tmp_path / "terminated.partial").exists()
    meta = yaml.safe_load((target / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == total and meta["custom_data"]["mode"] == "term"
    with Reader(target) as reader:
        assert sum(1 for _ in reader.messages()) == total
    from mcap.reader import make_reader

    with (target / "terminated.mcap").open("rb") as fh:
        assert make_reader(fh).get_summary().statistics.message_count == total  # footer + summary
    fr = read_bag(target).frames("/strut/daq/frames")
    np.testing.assert_array_equal(fr["sample_index"], np.arange(total * N_SAMPLES))


def test_signal_during_writes_in_process(tmp_path: Path) -> None:
    """A SIGTERM landing anywhere in a write loop closes the bag cleanly; the previous Python
    handler is chained instead of exiting."""
    calls: list[int] = []
    old = signal.signal(signal.SIGTERM, lambda signum, frame: calls.append(signum))
    try:
        w = BagWriter(tmp_path / "sig", {"k": "v"})
        w.close_on_signals([signal.SIGTERM])
        w.add_topic("/x", FLOAT64)
        payload = bytes(TS.serialize_cdr(T["std_msgs/msg/Float64"](data=1.0), FLOAT64))
        timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        n = 0
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                w.write("/x", n, payload)
            except BagError:
                break
            n += 1
        timer.join()
        assert w.closed and calls == [signal.SIGTERM]
        assert read_bag(tmp_path / "sig").message_count == n == w.message_count
    finally:
        signal.signal(signal.SIGTERM, old)


def test_close_deferred_when_interrupting_own_write(tmp_path: Path) -> None:
    w = BagWriter(tmp_path / "d", {})
    w.add_topic("/x", FLOAT64)
    w._busy.add(threading.get_ident())  # as if a signal handler ran inside write()
    assert w.close() is None and not w.closed
    w._busy.discard(threading.get_ident())
    w.write("/x", 1, T["std_msgs/msg/Float64"](data=2.0))  # finishes, then runs the deferred close
    assert w.closed and read_bag(tmp_path / "d").message_count == 1


def test_truncated_mcap_reads_complete_chunks(tmp_path: Path) -> None:
    """Cut a finished MCAP anywhere: what is read is a prefix of the messages, never garbage."""
    target = tmp_path / "full"
    with BagWriter(target, {}, flush_interval_s=1e9) as w:
        w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY)
        rng = np.random.default_rng(3)
        for k in range(6000):  # ~6.5 MB: several 1 MiB chunks
            dims, flat = frames.pack(frames.DAQ_CHANNELS, _daq_block(k, rng))
            w.write("/strut/daq/frames", T0_NS + k * 1_000_000, encode_float64_multiarray(dims, flat))
    data = (target / "full.mcap").read_bytes()
    counts = []
    for frac in (0.05, 0.3, 0.55, 0.8, 0.999):
        cut = tmp_path / f"cut{frac}"
        cut.mkdir()
        (cut / "cut.mcap").write_bytes(data[: int(len(data) * frac)])
        bag = read_bag(cut)
        n = bag.message_count
        counts.append(n)
        if n:
            fr = bag.frames("/strut/daq/frames")
            np.testing.assert_array_equal(fr["sample_index"], np.arange(n * N_SAMPLES))
    assert counts == sorted(counts)
    assert counts[0] == 0  # inside the first 1 MiB chunk: nothing complete yet
    assert 0 < counts[2] < 6000
    assert counts[-1] == 6000  # only the summary/footer lost: every chunk survives


def test_write_many_is_byte_identical_to_write(tmp_path: Path) -> None:
    """The batched writer gives the very bytes of one write per message, across several 1 MiB
    chunks, with a second topic interleaved and uneven batches; the flushed count follows."""
    rng = np.random.default_rng(5)
    msgs = []
    for k in range(3000):  # ~3.3 MB
        dims, flat = frames.pack(frames.DAQ_CHANNELS, _daq_block(k, rng))
        msgs.append((T0_NS + k * 1_000_000, encode_float64_multiarray(dims, flat)))
    cmd = T["std_msgs/msg/Float64"](data=1.5)
    bags = {}
    for mode in ("one", "many"):
        target = tmp_path / mode / "bag"  # one name: the name is in the MCAP's metadata record
        with BagWriter(target, {"k": "v"}, flush_interval_s=1e9) as w:
            w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY)
            w.add_topic("/strut/current/command", "std_msgs/msg/Float64")
            k = 0
            for size in (1, 7, 700, 1500, 792):
                batch = msgs[k:k + size]
                if mode == "one":
                    for ts, data in batch:
                        w.write("/strut/daq/frames", ts, data)
                else:
                    w.write_many("/strut/daq/frames", [ts for ts, _ in batch], [d for _, d in batch])
                w.write("/strut/current/command", batch[-1][0], cmd)
                k += size
            assert w.message_count == 3005
            assert 0 < w.flushed_message_count < 3005
            flushed = w.flushed_message_count
        bags[mode] = ((target / "bag.mcap").read_bytes(), flushed)
    assert bags["one"] == bags["many"]
    fr = read_bag(tmp_path / "many" / "bag").frames("/strut/daq/frames")
    np.testing.assert_array_equal(fr["sample_index"], np.arange(3000 * N_SAMPLES))
    with BagWriter(tmp_path / "bad", {}) as w:
        w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY)
        with pytest.raises(BagError, match="not CDR"):
            w.write_many("/strut/daq/frames", [1], [b"xx"])
        with pytest.raises(BagError, match="2 timestamps for 1 payloads"):
            w.write_many("/strut/daq/frames", [1, 2], [msgs[0][1]])


# --------------------------------------------------------------------------------------------
# fast decoders against rosbags' deserializer
# --------------------------------------------------------------------------------------------


def _multiarray(labels: list[str], sizes: list[int], data: np.ndarray, offset: int = 0) -> object:
    dims = [T["std_msgs/msg/MultiArrayDimension"](label=lab, size=s, stride=s) for lab, s in zip(labels, sizes)]
    return T["std_msgs/msg/Float64MultiArray"](layout=T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=offset),
                                               data=data)


@pytest.mark.parametrize("little_endian", [True, False])
def test_multiarray_decoder_matches_rosbags(little_endian: bool) -> None:
    rng = np.random.default_rng(11)
    for labels in ([], ["a"], ["ab", "abc"], ["channels:x_m,y_pa", "samples", "abcdefg"], [""]):
        for n in (0, 1, 3, 8):
            msgs = [_multiarray(labels, [n] * len(labels), rng.standard_normal(n), offset=len(labels))
                    for _ in range(17)]
            payloads = [bytes(TS.serialize_cdr(m, FLOAT64_MULTIARRAY, little_endian=little_endian)) for m in msgs]
            batch = decode_float64_multiarray(payloads, list(range(17)), typestore=TS)
            for i, m in enumerate(msgs):
                np.testing.assert_array_equal(batch.data[i], m.data)
            assert batch.dims == tuple((lab, n, n) for lab in labels) and batch.data_offset == len(labels)
    data = np.array([np.nan, -0.0, np.inf, 1e-310])
    raw = bytes(TS.serialize_cdr(_multiarray(["z"], [4], data), FLOAT64_MULTIARRAY, little_endian=little_endian))
    np.testing.assert_array_equal(decode_float64_multiarray([raw]).data[0], data)


def test_encode_float64_multiarray_is_rosbags_cdr() -> None:
    rng = np.random.default_rng(5)
    for labels in (["channels:" + ",".join(frames.DAQ_CHANNELS), "samples"], ["a", "bb", "ccc"], []):
        for n in (0, 1, 5):
            data = rng.standard_normal(n * max(len(labels), 1))
            dims = [(lab, n, n) for lab in labels]
            ref = bytes(TS.serialize_cdr(_multiarray(labels, [n] * len(labels), data, 2), FLOAT64_MULTIARRAY))
            assert encode_float64_multiarray(dims, data, 2) == ref


def test_multiarray_layout_change_is_an_error() -> None:
    a = bytes(TS.serialize_cdr(_multiarray(["x"], [2], np.zeros(2)), FLOAT64_MULTIARRAY))
    b = bytes(TS.serialize_cdr(_multiarray(["y"], [2], np.zeros(2)), FLOAT64_MULTIARRAY))
    with pytest.raises(BagError, match="different layout"):
        decode_float64_multiarray([a, a, b])
    with pytest.raises(BagError, match="truncated"):
        decode_float64_multiarray([a[:-3]])
    with pytest.raises(BagError, match="not a plain CDR"):
        decode_float64_multiarray([b"\x07\x07\x00\x00" + a[4:]])
    one = bytes(TS.serialize_cdr(T["std_msgs/msg/Float64"](data=1.5), FLOAT64))
    assert decode_float64([one + b"\x00" * 3]).value[0] == 1.5  # end padding rosbags also accepts
    with pytest.raises(BagError, match="unexpected bytes"):
        decode_float64([one + b"\x00" * 4])


@pytest.mark.parametrize("little_endian", [True, False])
def test_joint_state_pressure_float64_decoders_match_rosbags(little_endian: bool) -> None:
    rng = np.random.default_rng(2)
    js, fp, f64 = [], [], []
    for i in range(60):
        frame_id = "f" * (i % 6)  # varying lengths: several templates, alignment changes
        t_ns = T0_NS + i * 123_456_789
        k = 2
        js.append(T["sensor_msgs/msg/JointState"](
            header=_header(t_ns, frame_id), name=["strut", "aux"], position=rng.standard_normal(k),
            velocity=rng.standard_normal(k) if i % 3 else np.zeros(0), effort=rng.standard_normal(k)))
        fp.append(T["sensor_msgs/msg/FluidPressure"](header=_header(t_ns, frame_id),
                                                     fluid_pressure=float(rng.uniform(1e5, 2e7)),
                                                     variance=float(rng.uniform())))
        f64.append(T["std_msgs/msg/Float64"](data=float(rng.standard_normal())))

    def ser(msgs: list, typ: str) -> list[bytes]:
        return [bytes(TS.serialize_cdr(m, typ, little_endian=little_endian)) for m in msgs]

    with pytest.raises(BagError, match="different layout"):  # velocity empty in some messages
        decode_joint_state(ser(js, JOINT_STATE))
    same = [m for i, m in enumerate(js) if i % 3]
    b = decode_joint_state(ser(same, JOINT_STATE), typestore=TS)
    assert b.names == ("strut", "aux")
    for i, m in enumerate(same):
        np.testing.assert_array_equal(b.position_m[i], m.position)
        np.testing.assert_array_equal(b.velocity_m_s[i], m.velocity)
        np.testing.assert_array_equal(b.effort_n[i], m.effort)
        assert b.stamp_ns[i] == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    np.testing.assert_array_equal(b.joint("aux")["effort_n"], [m.effort[1] for m in same])
    empty_vel = [m for i, m in enumerate(js) if i % 3 == 0]
    b0 = decode_joint_state(ser(empty_vel, JOINT_STATE), typestore=TS)
    assert b0.velocity_m_s.shape == (len(empty_vel), 0)

    p = decode_fluid_pressure(ser(fp, FLUID_PRESSURE), typestore=TS)
    np.testing.assert_array_equal(p.fluid_pressure_pa, [m.fluid_pressure for m in fp])
    np.testing.assert_array_equal(p.variance_pa2, [m.variance for m in fp])
    np.testing.assert_array_equal(p.stamp_ns, [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in fp])
    f = decode_float64(ser(f64, FLOAT64), typestore=TS)
    np.testing.assert_array_equal(f.value, [m.data for m in f64])


# --------------------------------------------------------------------------------------------
# a 60 s campaign bag loads in a couple of seconds
# --------------------------------------------------------------------------------------------


def _stamped(template: bytes, t_ns: np.ndarray) -> list[bytes]:
    """Copies of a header-carrying CDR payload with the stamp replaced (fast test-bag writing)."""
    out = []
    for t in t_ns.tolist():
        b = bytearray(template)
        b[4:12] = int(t // 10**9).to_bytes(4, "little", signed=True) + int(t % 10**9).to_bytes(4, "little")
        out.append(bytes(b))
    return out


@pytest.fixture(scope="module")
def campaign_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """60 s at 10 kHz: 60 000 frames of 10 samples, plus joint states, pressures and current
    command at 1 kHz (300 000 messages)."""
    path = tmp_path_factory.mktemp("campaign") / "campaign_60s"
    n = 60_000
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    js = bytes(TS.serialize_cdr(T["sensor_msgs/msg/JointState"](
        header=_header(T0_NS), name=["strut"], position=np.array([0.1]), velocity=np.array([0.0]),
        effort=np.array([5e3])), JOINT_STATE))
    fp = bytes(TS.serialize_cdr(T["sensor_msgs/msg/FluidPressure"](header=_header(T0_NS), fluid_pressure=2e6,
                                                                   variance=0.0), FLUID_PRESSURE))
    cur = bytes(TS.serialize_cdr(T["std_msgs/msg/Float64"](data=1.0), FLOAT64))
    js_all, fp_all = _stamped(js, t_ns), _stamped(fp, t_ns)
    rng = np.random.default_rng(0)
    with BagWriter(path, CUSTOM) as w:
        for name, typ in (("/strut/daq/frames", FLOAT64_MULTIARRAY), ("/strut/joint_states", JOINT_STATE),
                          ("/strut/pressure/fluid", FLUID_PRESSURE), ("/strut/pressure/gas", FLUID_PRESSURE),
                          ("/strut/current/command", FLOAT64)):
            w.add_topic(name, typ)
        t_s = np.arange(N_SAMPLES) * 1e-4
        for k in range(n):
            blk = np.empty((C_DAQ, N_SAMPLES))
            blk[0] = T0_NS / 1e9 + k * 1e-3 + t_s
            blk[1] = np.arange(k * N_SAMPLES, (k + 1) * N_SAMPLES)
            blk[2:] = rng.standard_normal((C_DAQ - 2, 1))
            dims, flat = frames.pack(frames.DAQ_CHANNELS, blk)
            t = int(t_ns[k])
            w.write("/strut/daq/frames", t, encode_float64_multiarray(dims, flat))
            w.write("/strut/joint_states", t, js_all[k])
            w.write("/strut/pressure/fluid", t, fp_all[k])
            w.write("/strut/pressure/gas", t, fp_all[k])
            w.write("/strut/current/command", t, cur)
    return path


def test_campaign_bag_loads_fast(campaign_bag: Path) -> None:
    cpu0, wall0 = time.process_time(), time.perf_counter()
    bag = read_bag(campaign_bag)
    arrays = bag.load_arrays()
    fr = frame_series(arrays["/strut/daq/frames"], expected=frames.DAQ_CHANNELS)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    print(f"\n60 s campaign bag ({bag.message_count} messages): loaded in {cpu:.2f} s CPU, {wall:.2f} s wall")
    assert fr.n_samples == 600_000 and fr.sample_index_gaps()["missing_samples"] == 0
    assert len(arrays["/strut/joint_states"]) == 60_000
    np.testing.assert_array_equal(arrays["/strut/joint_states"].stamp_ns, arrays["/strut/pressure/gas"].stamp_ns)
    assert cpu < 3.0  # measured about 1.2 s CPU on a busy 2-core box

    # the chunk walker against rosbags' reader on this bag, a stretch in the middle
    lo, hi = T0_NS + 20_000_000_000, T0_NS + 20_050_000_000
    ours = [(m.timestamp_ns, m.topic, m.data) for m in bag.messages(start_ns=lo, stop_ns=hi)]
    with Reader(campaign_bag) as reader:
        ref = [(t, c.topic, bytes(d)) for c, t, d in reader.messages(start=lo, stop=hi)]
    assert ours == ref and len(ours) == 50 * 5


def test_inspect_campaign_bag_reports_gaps(campaign_bag: Path, tmp_path: Path) -> None:
    info = inspect_path(campaign_bag)
    (fr,) = info["frames"]
    assert fr["frames"] == 60_000 and fr["samples_per_frame"] == 10 and fr["missing_samples"] == 0
    assert fr["sample_rate_hz"] == pytest.approx(1e4, rel=1e-3)
    assert {t["name"]: t["rate_hz"] for t in info["topics"]}["/strut/daq/frames"] == pytest.approx(1000.0)
    assert info["custom_data"] == CUSTOM and info["version"] == 9

    # a bag with lost frames: drop frames 10-12 and 50
    gappy = tmp_path / "gappy"
    src = read_bag(campaign_bag)
    with BagWriter(gappy, {}) as w:
        w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY)
        for i, m in enumerate(src.messages(["/strut/daq/frames"], stop_ns=T0_NS + 100 * 1_000_000)):
            if i not in (10, 11, 12, 50):
                w.write(m.topic, m.timestamp_ns, m.data)
    g = inspect_path(gappy)["frames"][0]
    assert (g["frames"], g["missing_samples"], g["gaps"], g["lost_frames_est"]) == (96, 40, 2, 4)
    assert "40 missing in 2 gap(s)" in format_inspection(inspect_path(gappy))


# --------------------------------------------------------------------------------------------
# CSV runs and directories of runs
# --------------------------------------------------------------------------------------------


def _csv(path: Path, t: np.ndarray, extra: str = "") -> None:
    head = "time_s,displacement_m,current_a,p_fluid_pa,p_gas_pa" + extra
    rows = [f"{x:.6f},0.01,1.0,2000000,1500000" + (",12.5" * extra.count(",")) for x in t]
    path.write_text(head + "\n" + "\n".join(rows) + "\n")


def test_inspect_csv_and_directory(tmp_path: Path) -> None:
    runs = tmp_path / "campaign"
    runs.mkdir()
    t = np.arange(1000) * 1e-4
    _csv(runs / "a_sine.csv", t, ",force_n")
    _csv(runs / "b_gappy.csv", np.delete(t, np.r_[100:105, 700]))
    _write_rig_bag(runs / "c_bag", 20, {"test_kind": "hold"})
    info = inspect_path(runs / "a_sine.csv")
    assert info["rows"] == 1000 and info["rate_hz"] == pytest.approx(1e4)
    assert info["duration_s"] == pytest.approx(0.0999) and info["time_gaps"] == 0
    assert info["optional_columns"] == ["force_n"]
    g = inspect_path(runs / "b_gappy.csv")
    assert (g["time_gaps"], g["missing_samples"]) == (2, 6)
    d = inspect_path(runs)
    assert [Path(r["path"]).name for r in d["runs"]] == ["a_sine.csv", "b_gappy.csv", "c_bag"]
    text = format_inspection(d)
    assert "directory of 3 run(s)" in text and "gaps in time: 2" in text and "test_kind: hold" in text

    (runs / "d_bad.csv").write_text("time_s,displacement_m\n0,0\n")
    with pytest.raises(DataError) as err:
        inspect_path(runs)
    assert "d_bad.csv" in _one_line(err.value) and "missing column" in str(err.value)
    lenient = inspect_path(runs, strict=False)
    assert len(lenient["errors"]) == 1 and lenient["runs"][-1]["kind"] == "error"
    with pytest.raises(DataError, match="no such file"):
        inspect_path(tmp_path / "absent.csv")
