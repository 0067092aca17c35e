"""Benchmarks of mr_strut_hw, each beside a baseline measured in the same run.

1. Real time: hw_node (sim twin, 10 kHz, frames of 10, joint_states + pressures at 1 kHz) runs
   for DURATION s as its own process; its CPU (utime + stime from /proc) is measured over the
   window, and an in-bench subscriber measures each frame's lateness (receive time - time of its
   last sample).  Baseline: a no-physics publisher process sending the same 1 kHz of frames the
   same way (sleep-paced), so the ratio shows what the twin itself costs.
2. Campaign generation: the fast path (twin + sensor + bag writing) for the whole reference
   campaign; rig seconds per wall second and per CPU second.  Baseline: the bare model
   (StrutModel.simulate of every test in one call, no sensors, no bags) in the same process.

    .venv/bin/python bench/bench_hw.py [--duration 10]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in ("mr_strut_model", "mr_strut_hw"):
    sys.path.insert(0, str(ROOT / "src" / p))

from mr_strut_hw.hw_client import HwClient  # noqa: E402
from mr_strut_hw.testing import Proc, ros_env  # noqa: E402

BASELINE_PUB = r'''
import array, time, rclpy, numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from mr_strut_model.frames import DAQ_CHANNELS, pack
rclpy.init()
n = rclpy.create_node("baseline_pub", namespace="/strut")
qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
pub = n.create_publisher(Float64MultiArray, "daq/frames", qos)
dims, _ = pack(DAQ_CHANNELS, np.zeros((len(DAQ_CHANNELS), 10)))
lay = [MultiArrayDimension(label=a, size=b, stride=c) for a, b, c in dims]
print("ready", flush=True)
t0w, t0 = time.time(), time.monotonic(); k = 0
while True:
    k += 1
    due = t0 + k * 1e-3
    block = np.zeros((len(DAQ_CHANNELS), 10)); block[0] = t0w + (k * 10 - 10 + np.arange(10)) / 1e4 + 9e-4
    block[1] = k * 10 - 10 + np.arange(10)
    now = time.monotonic()
    if due > now: time.sleep(due - now)
    m = Float64MultiArray(); m.layout.dim = lay; d = array.array("d"); d.frombytes(block.tobytes()); m.data = d
    pub.publish(m)
'''


def cpu_s(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def measure_publisher(proc: Proc, client: HwClient, duration_s: float, settle_s: float = 2.0) -> dict[str, float]:
    client.wait(lambda: len(client.blocks) > 100, 60, "frames")
    time.sleep(settle_s)
    c0, w0 = cpu_s(proc.p.pid), time.monotonic()
    n0 = len(client.blocks)
    time.sleep(duration_s)
    c1, w1 = cpu_s(proc.p.pid), time.monotonic()
    with client.lock:
        blocks = client.blocks[n0:]
        rx = np.asarray(client.frame_rx_s[n0:])
    idx = np.concatenate([b[1] for b in blocks])
    late = rx - np.array([b[0, -1] for b in blocks])
    return {"cpu_frac": (c1 - c0) / (w1 - w0), "rate_hz": idx.size / (w1 - w0),
            "gaps": int(np.sum(np.diff(idx) != 1)), "late_p50_ms": 1e3 * float(np.median(late)),
            "late_p99_ms": 1e3 * float(np.percentile(late, 99)), "late_max_ms": 1e3 * float(late.max()),
            "on_time_frac": float(np.mean(late <= 1e-3))}


def bench_realtime(duration_s: float) -> None:
    tmp = Path(tempfile.mkdtemp())
    results = {}
    for k, (name, args) in enumerate((("baseline publisher (no physics)", None),
                                      ("hw_node sim twin", ["-p", "autostart:=active"]))):
        dom = 90 + k
        env = ros_env(dom)
        if args is None:
            proc = Proc([sys.executable, "-c", BASELINE_PUB], env, tmp / "base.log")
        else:
            proc = Proc.module("mr_strut_hw.hw_node", args, env, tmp / "hw.log")
        client = HwClient(dom)
        try:
            results[name] = measure_publisher(proc, client, duration_s)
        finally:
            client.close()
            proc.stop()
    print(f"real time, {duration_s:g} s window, 10 kHz in frames of 10 (1 kHz of messages):")
    for name, r in results.items():
        print(f"  {name:<32} CPU {100 * r['cpu_frac']:5.1f} % of one core, {r['rate_hz']:8.1f} samples/s, "
              f"gaps {r['gaps']}, lateness p50 {r['late_p50_ms']:.2f} ms p99 {r['late_p99_ms']:.2f} ms "
              f"max {r['late_max_ms']:.1f} ms, within 1 frame {100 * r['on_time_frac']:.1f} %")
    b, h = results["baseline publisher (no physics)"], results["hw_node sim twin"]
    print(f"  twin / baseline CPU ratio {h['cpu_frac'] / max(b['cpu_frac'], 1e-9):.2f}; "
          f"target: twin < 50 % of one core -> {'PASS' if h['cpu_frac'] < 0.5 else 'FAIL'}; "
          f"rate {'PASS' if abs(h['rate_hz'] - 1e4) < 100 else 'FAIL'}")
    shutil.rmtree(tmp, ignore_errors=True)


def bench_campaign(truth_spec: str) -> None:
    """Campaign generation with this truth, beside its bare simulation."""
    from mr_strut_hw.campaign import run_fast
    from mr_strut_hw.protocols import campaign_protocols
    from mr_strut_hw.twin import load_truth, make_model

    truth = load_truth(truth_spec)
    model = make_model(truth)
    protos = campaign_protocols()
    rig_s = sum(p.duration_s for p in protos)
    model.warm_up()  # kernel loaded before the clock starts
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    for p in protos:
        model.simulate(np.arange(p.n) / 1e4, p.x_demand_m, p.v_demand_m_s, p.current_a)
    r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    base_wall, base_cpu = t1 - t0, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    names = [p.name for p in protos]
    # in this process (kernel loaded): the batched bag writer against one write per frame
    from mr_strut_hw.campaign import record_test

    inproc = {}
    for batch in (False, True):
        tmp = Path(tempfile.mkdtemp())
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        for p in protos:
            record_test(p, truth, tmp / p.name, t0_s=1.7e9, model=model, batch_writes=batch)
        r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        inproc[batch] = (t1 - t0, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime))
        shutil.rmtree(tmp, ignore_errors=True)
        protos = campaign_protocols()  # a protocol is consumed by a run
    out = {}
    for jobs in (1, 2):
        tmp = Path(tempfile.mkdtemp())
        ra0, rc0, t0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN), \
            time.perf_counter()
        run_fast(names, truth_spec, tmp, jobs, 1e4, 10, 1.7e9, False, quiet=True)
        ra1, rc1, t1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN), \
            time.perf_counter()
        cpu = sum((b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime) for a, b in ((ra0, ra1), (rc0, rc1)))
        out[jobs] = (t1 - t0, cpu)
        shutil.rmtree(tmp, ignore_errors=True)
    effects = ", ".join(truth.params.effects) or "no effects"
    print(f"campaign generation, {truth_spec} ({effects}), {len(protos)} tests, {rig_s:.2f} s of rig time:")
    print(f"  baseline bare model.simulate    {rig_s / base_wall:6.1f}x real time (wall), "
          f"{rig_s / max(base_cpu, 1e-9):6.1f}x per CPU second")
    for batch, (wall, cpu) in inproc.items():
        label = "batched writes (default)" if batch else "one write per frame    "
        print(f"  in-process, {label} {rig_s / wall:6.1f}x real time (wall), {rig_s / max(cpu, 1e-9):6.1f}x per CPU s")
    print(f"  batched / per-frame writer speed-up: {inproc[False][1] / max(inproc[True][1], 1e-9):.2f}x (CPU)")
    for jobs, (wall, cpu) in out.items():
        print(f"  fast path, {jobs} process(es)        {rig_s / wall:6.1f}x real time (wall), "
              f"{rig_s / max(cpu, 1e-9):6.1f}x per CPU second (incl. process start-up)")
    best = max(rig_s / w for w, _ in out.values())
    print(f"  fast path / bare model (1 process, CPU): {(rig_s / out[1][1]) / (rig_s / base_cpu):.2f}; "
          f"target >= 50x real time -> {'PASS' if best >= 50 else 'FAIL'} (best {best:.1f}x)")
    print(f"  machine load average during the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--skip-realtime", action="store_true")
    a = ap.parse_args()
    if not a.skip_realtime:
        bench_realtime(a.duration)
    # the campaign command's default truth (the paper's model), then the reference bags' truth with
    # its four effects (minor loss's general valve solve, fluid inertia's implicit flow step, the
    # gas heat-transfer state, seal friction)
    from mr_strut_hw.campaign import REFERENCE_TRUTH

    for spec in ("truth_default.yaml", REFERENCE_TRUTH):
        bench_campaign(spec)
    return 0


if __name__ == "__main__":
    sys.exit(main())
