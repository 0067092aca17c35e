"""apply_rt_priority: every thread of the process under SCHED_FIFO, or a reason why not.

Run in a child process so that pytest's own scheduling is never changed."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from mr_strut_model.observer_node import apply_rt_priority
from mr_strut_model.params import ConfigError

CHILD = r"""
import json, os, threading, time
from mr_strut_model.observer_node import apply_rt_priority
ev = threading.Event()
early = threading.Thread(target=ev.wait)           # a thread that exists before (a DDS thread)
early.start()
why = apply_rt_priority(7)
late = threading.Thread(target=ev.wait)            # one started after: inherits the policy
late.start()
time.sleep(0.05)
pol = {t: os.sched_getscheduler(int(t)) for t in os.listdir("/proc/self/task")}
prio = {t: os.sched_getparam(int(t)).sched_priority for t in pol}
ev.set()
print(json.dumps({"why": why, "policies": list(pol.values()), "prios": list(prio.values())}))
"""


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no POSIX scheduling API")
def test_all_threads_fifo_or_a_reason():
    r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-1000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert len(out["policies"]) >= 3  # main, early, late (+ any the imports started)
    if out["why"]:  # no permission here: said why, nothing changed
        assert "refused" in out["why"] and os.SCHED_FIFO not in out["policies"]
    else:
        n = len(out["policies"])
        assert out["policies"] == [os.SCHED_FIFO] * n and out["prios"] == [7] * n


def test_zero_is_off_and_out_of_range_is_refused():
    assert apply_rt_priority(0) == ""
    assert os.sched_getscheduler(0) != os.SCHED_FIFO
    with pytest.raises(ConfigError, match="rt_priority: 100"):
        apply_rt_priority(100)
