"""``campaign``: the paper's whole campaign on the sim twin, one rosbag2 bag per test.

Fast path (default, no ROS needed): the twin runs as fast as possible through the very code the
node runs (:class:`~mr_strut_hw.acquisition.Acquisition` + :class:`~mr_strut_hw.backends.sim.SimBackend`
+ safety supervisor, current from the protocol), and its 10-sample daq/frames blocks are written
straight into the bag (rosbag2 v9, MCAP, zstd chunks), stamped with the time of each frame's last
sample.  ``--ros`` instead starts ``hw_node`` (real time) and ``recorder_node`` as processes per
test, over DDS.

custom_data of every bag: test_name, test_kind, excitation, currents_a, test_meta (JSON), truth
(the truth config, JSON), rig (rig parameters, JSON), generator, sample_rate_hz, frame_samples.

    python -m mr_strut_hw.campaign --out DIR [--truth truth_default.yaml] [--tests a,b] [--jobs 2]
    python -m mr_strut_hw.campaign --reference --out bags      # the reference bags of the repo

``--out`` follows ``mr_strut_model.outputs``: the bags are recorded into a new directory inside a
hidden temporary beside ``DIR`` and moved onto ``DIR`` once every test is recorded, so an
interrupted or failed campaign leaves nothing; an existing non-empty ``DIR`` is refused, and with
``--force`` replaced only when it holds nothing but this generator's bags.  Errors and signals
take ``mr_strut_model.cli.guarded``'s path (one line; exit 2, or 130 / 143 on SIGINT / SIGTERM).
"""
# ruff: noqa: E402  (the signal handlers go in before the heavy imports)

from __future__ import annotations

from mr_strut_model import interrupts  # the standard library's os, signal and threading only

if __name__ == "__main__":  # a command: Ctrl-C while the modules below load ends in one line, not a traceback
    interrupts.exit_on_signals("campaign")

import argparse
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from mr_strut_model.frames import DAQ_CHANNELS, pack
from mr_strut_model.io_csv import DataError
from mr_strut_model.params import RIG_PARAMETERS

from .acquisition import CH, Acquisition
from .backends.sim import SimBackend
from .protocols import Protocol, campaign_protocols
from .safety import SafetyLimits, SafetySupervisor
from .twin import TruthConfig, load_truth, make_model

FRAMES_TOPIC = "/strut/daq/frames"
REFERENCE_TRUTH = "truth_reference.yaml"
# The reference bags hold the whole campaign (30 tests, ~43 s of rig time, ~13 MB with zstd chunks).
REFERENCE_T0_S = 1_767_225_600.0  # 2026-01-01T00:00:00Z: fixed, so regenerated bags are identical


def custom_data(protocol: Protocol, truth: TruthConfig, fs_hz: float, frame_samples: int,
                generator: str) -> dict[str, str]:
    meta = protocol.meta
    currents = sorted({float(c) for c in np.unique(protocol.current_a)})
    rig = {p.name: truth.params.values[p.name] for p in RIG_PARAMETERS}
    return {
        "test_name": protocol.name,
        "test_kind": str(meta.get("test_kind", protocol.kind)),
        "excitation": str(meta.get("excitation", protocol.name)),
        "currents_a": json.dumps(currents),
        "test_meta": json.dumps(meta, sort_keys=True, default=float),
        "truth": truth.describe_json(),
        "rig": json.dumps(rig, sort_keys=True),
        "generator": generator,
        "sample_rate_hz": f"{fs_hz:g}",
        "frame_samples": str(frame_samples),
        "duration_s": f"{protocol.duration_s:.6f}",
    }


def record_test(protocol: Protocol, truth: TruthConfig, out: Path, fs_hz: float = 10_000.0,
                frame_samples: int = 10, t0_s: float | None = None, block_samples: int = 2000,
                ideal_sensor: bool = False, model: Any = None, batch_writes: bool = True) -> dict[str, Any]:
    """Run one protocol on the twin as fast as possible and write its bag at ``out`` (must not exist).

    ``batch_writes``: hand each block's frames to the bag writer at once (the default; the same
    bytes as one write per frame, which ``False`` does: the benchmark's reference)."""
    from mr_strut_model.bagio import BagWriter, encode_float64_multiarray

    t_start = time.perf_counter()
    backend = SimBackend(truth, fs_hz, frame_samples, realtime=False, t0_s=t0_s, ideal_sensor=ideal_sensor,
                         model=model)
    truth.sensor.restart(protocol.name)  # this test's noise: a function of (seed, test name) only
    sup = SafetySupervisor(SafetyLimits(i_max_a=truth.params.values["i_max_a"]))
    sup.set_enabled(True)
    acq = Acquisition(backend, sup, protocol, current_source="protocol")
    data = custom_data(protocol, truth, fs_hz, frame_samples, "mr_strut_hw.campaign (fast path, no DDS)")
    # bulk generation: no fsync per bag; chunks closed by size only, so regenerated bags are identical
    writer = BagWriter(out, data, fsync_on_close=False, flush_interval_s=1e9)
    try:
        writer.add_topic(FRAMES_TOPIC, "std_msgs/msg/Float64MultiArray", "reliable")
        acq.open()
        block_samples -= block_samples % frame_samples
        dims = pack(DAQ_CHANNELS, np.zeros((len(DAQ_CHANNELS), frame_samples)))[0]
        n_bytes = len(DAQ_CHANNELS) * frame_samples * 8
        template = encode_float64_multiarray(dims, np.zeros(len(DAQ_CHANNELS) * frame_samples))
        prefix = template[:len(template) - n_bytes]  # the CDR up to the data: the same for every frame
        n_total = -(-protocol.n // frame_samples) * frame_samples  # whole frames covering the test
        done = 0
        faults: list[str] = []
        while done < n_total:
            n = min(block_samples, n_total - done)
            block, new = acq.step(n)
            faults += [f.message for f in new]
            # frames as (frame, channel, sample): each frame's channel-major bytes are contiguous
            nf = n // frame_samples
            per_frame = np.ascontiguousarray(block.reshape(len(DAQ_CHANNELS), nf, frame_samples).transpose(1, 0, 2),
                                             dtype="<f8")
            stamps = [int(round(t * 1e9)) for t in block[CH["time_s"], frame_samples - 1::frame_samples].tolist()]
            payloads = [prefix + f.tobytes() for f in per_frame]
            if batch_writes:
                writer.write_many(FRAMES_TOPIC, stamps, payloads)
            else:
                for stamp_ns, payload in zip(stamps, payloads, strict=True):
                    writer.write(FRAMES_TOPIC, stamp_ns, payload)
            done += n
        acq.close()
        cnt = sup.counters
        writer.set_custom_data("safety", json.dumps({"faults": faults, "commands_clamped": cnt.clamped}))
    except BaseException:
        writer.abort()
        raise
    writer.close()
    elapsed = time.perf_counter() - t_start
    return {"test": protocol.name, "bag": str(out), "samples": done, "duration_s": done / fs_hz,
            "elapsed_s": elapsed, "faults": faults}


_TRUTHS: dict[tuple[str, bool], tuple[TruthConfig, Any]] = {}


def _loaded(truth_spec: str, ideal: bool) -> tuple[TruthConfig, Any]:
    """The truth and its compiled (warmed-up) model: once per process, not per test."""
    if (truth_spec, ideal) not in _TRUTHS:
        truth = load_truth(truth_spec)
        model = make_model(truth)
        model.warm_up()
        from mr_strut_model.bagio import preload_writer

        preload_writer()
        _TRUTHS[(truth_spec, ideal)] = (truth, model)
    return _TRUTHS[(truth_spec, ideal)]


def _worker(args: tuple[str, str, str, float, int, float | None, bool]) -> dict[str, Any]:
    name, truth_spec, out, fs_hz, frame_samples, t0_s, ideal = args
    truth, model = _loaded(truth_spec, ideal)
    protocol = campaign_protocols(fs_hz, [name])[0]
    return record_test(protocol, truth, Path(out), fs_hz, frame_samples, t0_s, ideal_sensor=ideal, model=model)


def run_fast(tests: list[str], truth_spec: str, out_dir: Path, jobs: int, fs_hz: float, frame_samples: int,
             t0_s: float | None, ideal: bool, quiet: bool = False) -> list[dict[str, Any]]:
    _loaded(truth_spec, ideal)  # fail early (one line) before any bag; forked workers inherit it
    todo = [(n, truth_spec, str(out_dir / n), fs_hz, frame_samples, t0_s, ideal) for n in tests]
    results: list[dict[str, Any]] = []
    if jobs <= 1:
        for item in todo:
            results.append(_worker(item))
            if not quiet:
                _progress(results[-1])
        return results
    # Forked workers inherit the loaded truth and compiled kernel (a spawned one spends ~1 s on
    # imports and the kernel cache, as long as the whole campaign takes); longest tests first so
    # the processes finish together.  Results are reported in the order asked for.
    ctx = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
    length = {p.name: p.n for p in campaign_protocols(fs_hz, list(tests))}
    order = sorted(range(len(todo)), key=lambda k: -length[todo[k][0]])
    done: dict[int, dict[str, Any]] = {}
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx,
                               initializer=interrupts.worker_leaves_interrupts_to_parent)
    try:
        # the workers are forked at the first submit: with SIGINT and SIGTERM held back, so that
        # none runs this process's handlers before its initializer has set its own
        with interrupts.workers_start_blocked():
            futures = {pool.submit(_worker, todo[k]): k for k in order}
        for fut in as_completed(futures):
            done[futures[fut]] = fut.result()
            if not quiet:
                _progress(done[futures[fut]])
    except BaseException:
        interrupts.stop_workers_now(pool)
        raise
    pool.shutdown(wait=True)
    return [done[k] for k in range(len(todo))]


def _progress(res: dict[str, Any]) -> None:
    extra = f"  FAULTS: {'; '.join(res['faults'])}" if res["faults"] else ""
    print(f"  {res['test']:<32} {res['duration_s']:7.3f} s of rig time in {res['elapsed_s']:6.2f} s{extra}",
          flush=True)


def run_ros(tests: list[str], truth_spec: str, out_dir: Path, fs_hz: float, frame_samples: int,
            quiet: bool = False) -> list[dict[str, Any]]:
    """The same campaign over DDS: per test a recorder_node and a hw_node (real time, current from
    the protocol), on the domain in ROS_DOMAIN_ID.  The hw node starts unconfigured; once the
    recorder's subscription is matched this process configures and activates it through the
    lifecycle services (no sleep-and-hope), and the node exits when its protocol is done."""
    from .hw_client import ClientTimeout, HwClient

    truth = load_truth(truth_spec)
    py = sys.executable
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    client = HwClient(int(env.get("ROS_DOMAIN_ID", "0")), frames=False)
    results = []
    try:
        for name in tests:
            protocol = campaign_protocols(fs_hz, [name])[0]
            bag = out_dir / name
            data = custom_data(protocol, truth, fs_hz, frame_samples, "mr_strut_hw.campaign --ros (hw_node + recorder)")
            t_start = time.perf_counter()
            rec = subprocess.Popen([py, "-m", "mr_strut_hw.recorder_node", "--ros-args", "-p", f"bag_path:={bag}",
                                    "-p", "custom_data_json:='" + json.dumps(data).replace("'", "''") + "'",
                                    "-p", "topics:=['/strut/daq/frames', '/diagnostics']"], env=env)
            hw = subprocess.Popen([py, "-m", "mr_strut_hw.hw_node", "--ros-args", "-p", f"protocol:={name}",
                                   "-p", f"truth_config:={truth.source}", "-p", "current_source:=protocol",
                                   "-p", "exit_when_done:=true", "-p", f"sample_rate_hz:={fs_hz:.1f}",
                                   "-p", f"frame_samples:={frame_samples}"], env=env)
            try:
                client.wait_services(60.0)
                client.wait_matched("/strut/daq/frames", publishers=1, subscribers=1, timeout_s=60.0)
                time.sleep(0.3)  # both ends of the match settled
                if not (client.transition("configure") and client.transition("activate")):
                    raise DataError(f"{bag}: hw_node refused configure/activate")
                rc_hw = hw.wait(timeout=protocol.duration_s + 120)
                time.sleep(0.5)  # the last frames reach the recorder
                rec.send_signal(signal.SIGINT)
                rc_rec = rec.wait(timeout=60)
            except ClientTimeout as exc:
                raise DataError(f"{bag}: {exc}") from None
            finally:
                for p in (hw, rec):
                    if p.poll() is None:
                        p.kill()
                        p.wait(10)
            if rc_hw or rc_rec:
                raise DataError(f"{bag}: hw_node exit {rc_hw}, recorder exit {rc_rec}")
            res = {"test": name, "bag": str(bag), "samples": protocol.n, "duration_s": protocol.duration_s,
                   "elapsed_s": time.perf_counter() - t_start, "faults": []}
            results.append(res)
            if not quiet:
                _progress(res)
    finally:
        client.close()
    return results


def bags_size_bytes(out_dir: Path) -> int:
    return sum(f.stat().st_size for f in out_dir.rglob("*") if f.is_file())


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="campaign", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="a new directory for the bags (one per test)")
    ap.add_argument("--force", action="store_true",
                    help="replace this generator's own earlier campaign (a directory of its bags and nothing else)")
    ap.add_argument("--truth", default=None, help="truth config (name in share/mr_strut_hw/config or path); "
                    "default truth_default.yaml, or truth_reference.yaml with --reference")
    ap.add_argument("--reference", action="store_true",
                    help="the reference bags: reference truth, fixed start time (identical on regeneration)")
    ap.add_argument("--tests", default="", help="comma-separated test names (default: the whole campaign)")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="parallel processes (fast path)")
    ap.add_argument("--ros", action="store_true", help="run over DDS: hw_node in real time + recorder_node")
    ap.add_argument("--ideal-sensor", action="store_true", help="no noise, no quantisation")
    ap.add_argument("--t0", type=float, default=None, help="absolute time of sample 0 [s since epoch]")
    ap.add_argument("--quiet", action="store_true")
    return ap


GENERATOR = "mr_strut_hw.campaign"


def main(argv: Sequence[str] | None = None) -> int:
    from mr_strut_model.cli import guarded

    a = build_parser().parse_args(argv)
    return guarded("campaign", lambda: _campaign(a))


def _campaign(a: argparse.Namespace) -> int:
    from mr_strut_model import outputs

    fs_hz, frame_samples = 10_000.0, 10
    truth_spec = a.truth or (REFERENCE_TRUTH if a.reference else "truth_default.yaml")
    owner = outputs.owned_bag_directory(GENERATOR)
    outputs.plan(a.out, "dir", inputs=[a.truth] if a.truth and Path(a.truth).exists() else [], force=a.force,
                 owner=owner, command="campaign")
    all_names = [p.name for p in campaign_protocols(fs_hz)]
    if a.tests:
        tests = [t.strip() for t in a.tests.split(",") if t.strip()]
        campaign_protocols(fs_hz, tests)  # unknown names refused
    else:
        tests = all_names
    t0 = a.t0 if a.t0 is not None else (REFERENCE_T0_S if a.reference else None)
    load_truth(truth_spec)
    stage = outputs.stage_directory(a.out, owner=owner, command="campaign")
    if not a.quiet:
        print(f"campaign: {len(tests)} tests, truth {truth_spec}, {'over DDS' if a.ros else 'fast path'} -> {a.out}")
    t_start = time.perf_counter()
    if a.ros:
        results = run_ros(tests, truth_spec, stage.path, fs_hz, frame_samples, a.quiet)
    else:
        results = run_fast(tests, truth_spec, stage.path, max(1, a.jobs), fs_hz, frame_samples, t0, a.ideal_sensor,
                           a.quiet)
    wall = time.perf_counter() - t_start
    out = stage.commit()
    for r in results:  # where the bags are now
        r["bag"] = str(out / Path(r["bag"]).name)
    rig_s = sum(r["duration_s"] for r in results)
    size = bags_size_bytes(out)
    print(f"campaign: {len(results)} bags, {rig_s:.2f} s of rig time in {wall:.2f} s ({rig_s / wall:.1f}x real time), "
          f"{size / 1e6:.2f} MB in {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
