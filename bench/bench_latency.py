"""Sample-to-command latency of the live chain at 1 kHz frames over DDS, against a baseline.

Run: ``python bench/bench_latency.py [--duration 60]``.

Two phases in one run, each ``--duration`` seconds, each on its own ROS domain:

* baseline: rig -> echo node -> rig (the echo answers every frame with a Float64 at once:
  the floor set by Python rclpy + Fast DDS on this machine);
* system: rig -> observer_node + controller_node -> rig (the controller answers each frame
  using the observer's newest state, as on the rig).

The rig process stands in for the hw node: it publishes ``daq/frames`` (10 samples at 10 kHz
per frame, 1 kHz of frames; the samples are a 0.1 m/s compression from the strut model, time
stamped with the wall clock) and records when each ``current/command`` arrives and the
``controller/status`` rows (one per command, in the same order, naming the DAQ sample the command
answers; the controller sends them ten to a message).  Latency = receipt time of the k-th command -
time stamp of the DAQ sample that the k-th status row names.  A control period is
missed when a frame gets no command before the next frame is sent + one period.  The first
second of frames (WARMUP_S) is sent but not counted.  CPU per process from /proc over the
phase.  A third phase runs the loop's processes (the rig stand-in, as the hw node's
``rt_priority`` would, and the controller) under SCHED_FIFO (``--rt-priority``, default 50),
the observer at normal priority, and a fourth its floor: the echo node and the rig stand-in
under SCHED_FIFO at the same priority.  Targets: p99 < 3 ms, no missed period.

What limits it, per phase: how many missed periods fall in a stall of the rig stand-in's own send
loop (a frame sent > 1.5 periods late: the machine, not the nodes, stopped), and the host's steal
time over the phase (/proc/stat: CPU time the hypervisor took from this VM).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SRC = [str(ROOT / "src" / p) for p in ("mr_strut_model", "mr_strut_hw", "mr_strut_controller")]
sys.path[:0] = SRC
FRAME_N = 10
FS = 10_000.0
WARMUP_S = 1.0  # the rig stand-in's first second (its own first-publish stalls of up to 70 ms) is not counted


def cpu_s(pid: int) -> float:
    parts = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def steal_s() -> float:
    """CPU time the hypervisor took from this virtual machine's vCPUs so far [s] (/proc/stat
    'steal', summed over CPUs; tick resolution)."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else float("nan")


def rig(duration_s: float, out: str, rt_priority: int = 0) -> None:
    """The hw-node stand-in: publish frames at 1 kHz, record commands and status (``rt_priority``:
    under SCHED_FIFO as the hw node's ``rt_priority`` parameter puts it)."""
    import rclpy
    from std_msgs.msg import Float64, Float64MultiArray

    from mr_strut_model import excitation, frames
    from mr_strut_model.observer_node import FRAMES_QOS, block_msg, msg_data, msg_dims
    from mr_strut_model.params import load_parameter_set
    from mr_strut_model.strut import StrutModel

    ps = load_parameter_set("identified")
    run = excitation.constant_velocity(0.1, 0.5, stroke_m=0.04)
    pr = StrutModel(ps).simulate(run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    base = np.vstack([run.time_s, np.zeros(run.n), run.displacement_m, run.velocity_m_s, run.current_a,
                      run.current_a, pr.p_fluid_pa, pr.p_gas_pa, pr.force_n, run.displacement_m])
    rclpy.init()
    node = rclpy.create_node("bench_rig", namespace="/strut")
    pub = node.create_publisher(Float64MultiArray, "daq/frames", FRAMES_QOS)
    cmd_t: list[tuple[float, float]] = []  # (receipt time, current) per command
    status: list[tuple[float, float, float]] = []  # (DAQ sample time, sample index, current) per command
    node.create_subscription(Float64, "current/command", lambda m: cmd_t.append((time.time(), m.data)), 1000)

    def on_status(m):
        b = frames.unpack(msg_dims(m), msg_data(m))
        status.extend(zip(b.data[0].tolist(), b.data[1].tolist(), b.data[6].tolist(), strict=True))
    node.create_subscription(Float64MultiArray, "controller/status", on_status, FRAMES_QOS)
    from mr_strut_model.observer_node import make_executor

    ex = make_executor()  # the nodes' executor, so that the stand-in costs what the hw node does
    ex.add_node(node)
    from mr_strut_model.observer_node import apply_rt_priority

    why = apply_rt_priority(rt_priority)
    if why:
        raise SystemExit(f"bench_rig: {why}")
    stop = threading.Event()
    th = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)])
    th.start()
    while node.count_subscribers("/strut/daq/frames") < 1:
        time.sleep(0.05)
    time.sleep(1.0)
    sent: list[tuple[float, float]] = []
    period = FRAME_N / FS
    t_next = time.time()
    k = 0
    idx0 = 0
    t_measure = time.time() + WARMUP_S  # frames before this are sent but not counted
    t_end = t_measure + duration_s
    while time.time() < t_end:
        while True:
            now = time.time()
            if now >= t_next:
                break
            if t_next - now > 3e-4:
                time.sleep(t_next - now - 2e-4)
        j = (k * FRAME_N) % (run.n - FRAME_N)
        blk = base[:, j:j + FRAME_N].copy()
        now = time.time()
        blk[0] = now - (FRAME_N - 1 - np.arange(FRAME_N)) / FS
        blk[1] = idx0 + np.arange(FRAME_N)
        pub.publish(block_msg(frames.DAQ_CHANNELS, blk))
        sent.append((now, float(blk[1, -1])))
        idx0 += FRAME_N
        k += 1
        t_next += period
        if t_next < time.time() - period:  # fell behind: do not burst, count it
            t_next = time.time()
    time.sleep(0.5)
    stop.set()
    th.join()
    Path(out).write_text(json.dumps({"sent": sent, "cmd_t": cmd_t, "status": status, "t_measure": t_measure}))
    node.destroy_node()
    rclpy.shutdown()


def echo(rt_priority: int = 0) -> None:
    """Baseline: answer every frame at once with a command and a status row (the same messages:
    status rows ten to a message), in the nodes' own main loop (run_node: their executor,
    signals, shutdown) -- the floor the observer + controller could reach."""
    import rclpy
    from std_msgs.msg import Float64, Float64MultiArray

    from mr_strut_controller.controller_node import STATUS_CHANNELS
    from mr_strut_model import frames
    from mr_strut_model.observer_node import FRAMES_QOS, apply_rt_priority, block_msg, msg_data, msg_dims, run_node

    def make_node():
        node = rclpy.create_node("bench_echo", namespace="/strut")
        cmd = node.create_publisher(Float64, "current/command", 10)
        st = node.create_publisher(Float64MultiArray, "controller/status", FRAMES_QOS)
        rows: list[np.ndarray] = []

        def cb(m):
            b = frames.unpack(msg_dims(m), msg_data(m))
            i_a = float(b.data[1, -1] % 997) * 1e-3  # a current that names the frame (see analyse)
            cmd.publish(Float64(data=i_a))
            row = np.zeros(len(STATUS_CHANNELS))
            row[0], row[1], row[6] = b.data[0, -1], b.data[1, -1], i_a
            rows.append(row)
            if len(rows) == 10:
                st.publish(block_msg(STATUS_CHANNELS, np.column_stack(rows)))
                rows.clear()
        node.create_subscription(Float64MultiArray, "daq/frames", cb, FRAMES_QOS)
        why = apply_rt_priority(rt_priority)  # after the subscription: the DDS threads exist now
        if why:
            node.get_logger().warn(why)
        return node

    run_node(make_node, "bench_echo", [sys.argv[0]])


def analyse(path: str) -> dict[str, float]:
    d = json.loads(Path(path).read_text())
    sent = np.array(d["sent"])
    # the k-th status row describes the k-th command (both published in order by one thread,
    # both reliable) and names the DAQ sample (time, index) it answers; the two subscriptions
    # may have matched a few messages apart, so align the lists on the commanded current
    cmd = np.array(d["cmd_t"]).reshape(-1, 2)
    status = np.array(d["status"]).reshape(-1, 3)
    best = (-1, 0)
    for k0 in range(-50, 51):  # cmd[k + k0] <-> status[k]
        a, b = max(0, -k0), min(len(status), len(cmd) - k0)
        if b - a > 0:
            best = max(best, (int(np.sum(cmd[a + k0:b + k0, 1] == status[a:b, 2])), k0))
    k0 = best[1]
    a, b = max(0, -k0), min(len(status), len(cmd) - k0)
    cmd_t, status = cmd[a + k0:b + k0, 0], status[a:b]
    aligned = best[0] / max(b - a, 1)
    if aligned < 0.99:
        raise SystemExit(f"{path}: commands and status rows do not pair up ({aligned:.1%} match)")
    t_measure = float(d.get("t_measure", -np.inf))
    keep = status[:, 0] >= t_measure  # rows answering the warm-up's frames (or watchdog rows before it) go
    cmd_t, status = cmd_t[keep], status[keep]
    sent = sent[sent[:, 0] >= t_measure]
    answered = np.isfinite(status[:, 1])  # NaN index: a safe-current command from the watchdog timer
    lat = cmd_t[answered] - status[answered, 0]
    idx_answer = dict(zip(status[answered, 1], cmd_t[answered], strict=True))
    period = FRAME_N / FS
    missed_t = []
    for t_sent, idx in sent:
        t_cmd = idx_answer.get(idx)
        if t_cmd is None or t_cmd > t_sent + 2 * period:
            missed_t.append(t_sent)
    missed = len(missed_t)
    gaps = np.diff(sent[:, 0])
    # a missed period whose answer window [sent, sent + 2 periods] overlaps a stall of the rig
    # stand-in's own send loop (a frame sent > 1.5 periods after the one before) fell in a
    # machine-wide stall: the rig process, at the loop's priority, could not run either
    late = np.flatnonzero(gaps > 1.5 * period)
    st0, st1 = sent[late, 0], sent[late + 1, 0]
    in_stall = 0
    for t_sent in missed_t:
        k = int(np.searchsorted(st0, t_sent + 2 * period))  # stalls that start before the window ends
        if k and np.any(st1[:k] > t_sent):
            in_stall += 1
    return {"frames": int(len(sent)), "commands": len(d["cmd_t"]), "status_rows": len(d["status"]),
            "answered_frames": int(answered.sum()),
            "latency_median_ms": float(np.median(lat) * 1e3) if lat.size else float("nan"),
            "latency_p99_ms": float(np.percentile(lat, 99) * 1e3) if lat.size else float("nan"),
            "latency_max_ms": float(np.max(lat) * 1e3) if lat.size else float("nan"),
            "missed_periods": int(missed), "missed_in_rig_stalls": int(in_stall),
            "rig_late_frames": int(late.size)}


def phase(name: str, duration: float, domain: int, procs: list[list[str]], tmp: Path, rt_priority: int = 0) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join(SRC))
    logs = [open(tmp / f"{name}_{i}.log", "w") for i in range(len(procs))]  # noqa: SIM115
    ps = [subprocess.Popen(a, env=env, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT) for a, f in zip(procs, logs,
                                                                                                     strict=True)]
    time.sleep(8.0)  # start-up (the observer compiles / loads its kernels)
    out = tmp / f"{name}.json"
    rig_p = subprocess.Popen([sys.executable, __file__, "--role", "rig", "--duration", str(duration), "--out",
                              str(out), "--rt-priority", str(rt_priority)], env=env, cwd=ROOT)
    time.sleep(1.5)
    c0 = {p.pid: cpu_s(p.pid) for p in [*ps, rig_p]}
    s0 = steal_s()
    t0 = time.time()
    rig_p.wait()
    wall = time.time() - t0
    steal = steal_s() - s0
    c1 = {p.pid: cpu_s(p.pid) for p in ps if p.poll() is None}
    for p in ps:
        p.send_signal(2)
        p.wait(20)
    for f in logs:
        f.close()
    res = analyse(str(out))
    res["host_steal_ms"] = round(1e3 * steal, 1)
    res["cpu_pct"] = {" ".join(a[-3:]): round(100 * (c1.get(p.pid, c0[p.pid]) - c0[p.pid]) / wall, 1)
                      for a, p in zip(procs, ps, strict=True)}
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per phase (default 60)")
    ap.add_argument("--role", choices=["bench", "rig", "echo"], default="bench")
    ap.add_argument("--out", default="")
    ap.add_argument("--rt-priority", type=int, default=50,
                    help="SCHED_FIFO priority of the controller and the rig stand-in in the third phase "
                         "(0: skip that phase)")
    a = ap.parse_args()
    if a.role == "rig":
        rig(a.duration, a.out, a.rt_priority)
        return 0
    if a.role == "echo":
        echo(a.rt_priority)
        return 0
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_latency_{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=True)
    dom = 200 + os.getpid() % 30
    base_plain = phase("baseline", a.duration, dom, [[sys.executable, __file__, "--role", "echo"]], tmp)
    def nodes(rt: int) -> list[list[str]]:
        return [[sys.executable, "-m", "mr_strut_model.observer_node"],
                [sys.executable, "-m", "mr_strut_controller.controller_node", "--ros-args", "-p",
                 "mode:=dp_tracking", "-p", f"rt_priority:={rt}"]]

    system = phase("system", a.duration, dom + 1, nodes(0), tmp)
    print(f"baseline (echo node): {json.dumps(base_plain)}")
    print(f"system (observer + controller): {json.dumps(system)}")
    results = {"system": system}
    if a.rt_priority > 0:
        # the loop's processes (rig stand-in = hw node, controller) under SCHED_FIFO, the observer
        # (off the loop's path: the controller takes its newest state) at normal priority
        results["system_rt"] = phase("system_rt", a.duration, dom + 2, nodes(a.rt_priority), tmp, a.rt_priority)
        print(f"system, loop under SCHED_FIFO {a.rt_priority}: {json.dumps(results['system_rt'])}")
        # its floor: the echo node and the rig stand-in under SCHED_FIFO at the same priority
        base_rt = phase("baseline_rt", a.duration, dom + 3, [[sys.executable, __file__, "--role", "echo",
                                                               "--rt-priority", str(a.rt_priority)]],
                        tmp, a.rt_priority)
        print(f"baseline under SCHED_FIFO {a.rt_priority} (echo node): {json.dumps(base_rt)}")
    for name, res in results.items():
        base = base_rt if name == "system_rt" else base_plain
        for key in ("latency_median_ms", "latency_p99_ms"):
            print(f"{name} {key}: {res[key]:.2f} ms, baseline {base[key]:.2f} ms, ratio {res[key] / base[key]:.2f}")
        print(f"{name} missed periods: {res['missed_periods']} of {res['frames']} "
              f"({100 * res['missed_periods'] / max(res['frames'], 1):.2f} %), baseline {base['missed_periods']}; "
              f"{res['missed_in_rig_stalls']} of them in a stall of the rig stand-in itself "
              f"(baseline {base['missed_in_rig_stalls']}); host steal {res['host_steal_ms']:.0f} ms "
              f"(baseline phase {base['host_steal_ms']:.0f} ms)")
        ok = res["latency_p99_ms"] < 3.0 and res["missed_periods"] == 0
        print(f"{name} targets (p99 < 3 ms, no missed period): {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
