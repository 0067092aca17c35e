"""Ctrl-C and SIGTERM never leave half an output.

SIGINT and SIGTERM at drawn moments during ``validate --json``, ``report --out``, ``simulate
--out`` and ``mr_strut_hw.campaign --out`` (real processes, all started at once to keep the test
short): afterwards the output is either complete or absent, no temporary is left beside it, and
the process ended with exit 0 (it finished first) or 128 + the signal with one line, never a
traceback.  The moments are counted from when the command's own handler exists (the kernel's
record of the process's caught signals: SIGTERM, which the interpreter alone never catches), so
the interpreter's own start-up is not what is tested.  ``make test`` draws them from fixed seeds
(the same moments every run); the soak run in ``make test-full`` draws a new seed and prints it,
and ``MR_STRUT_SIGNAL_SEED=N`` reruns one.  Ctrl-C to ``campaign --jobs 2`` while its worker
processes start is one line and exit 130 too.  A signal that arrives while an output is being
renamed into place is held until the rename is done (in process, at that exact moment).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mr_strut_model.bagio import read_bag
from mr_strut_model.cli import main

ROOT = Path(__file__).resolve().parents[1]
REF_BAG = ROOT / "bags" / "quasi_steady_v0.1_i1"
CAMPAIGN_TESTS = ("quasi_steady_v0.1_i1", "quasi_steady_v0.03_i0", "sinusoid_a25mm_f1_i0")
# 555982314 sent the campaign its SIGINT 0.22 s after start, while it was still loading
SEEDS = (555982314, 20261225)
SOAK_SEED = int(os.environ.get("MR_STRUT_SIGNAL_SEED", random.SystemRandom().randrange(1 << 30)))


def _complete_json(out: Path) -> None:
    assert "tests" in json.loads(out.read_text())


def _complete_report(out: Path) -> None:
    marker = json.loads((out / ".mr-strut-output.json").read_text())
    assert "index.html" in marker["files"]
    for f in marker["files"]:
        assert (out / f).is_file(), f


def _complete_bag(out: Path) -> None:
    with read_bag(out) as b:
        assert b.frames("/strut/daq/frames").n_samples > 1000


def _complete_campaign(out: Path) -> None:
    assert sorted(p.name for p in out.iterdir()) == sorted(CAMPAIGN_TESTS)
    for name in CAMPAIGN_TESTS:
        _complete_bag(out / name)


# command (argv after the interpreter, {out} the output), output name, check, typical run time [s]
CASES = {
    "validate": (["-m", "mr_strut_model.cli", "validate", "run.csv", "--quiet", "--json", "{out}"], "v.json",
                 _complete_json, 6.0),
    "report": (["-m", "mr_strut_model.cli", "report", "run.csv", "--no-fit", "--quiet", "--out", "{out}"], "rep",
               _complete_report, 10.0),
    "simulate": (["-m", "mr_strut_model.cli", "simulate", str(REF_BAG), "--out", "{out}"], "nb", _complete_bag, 6.0),
    "campaign": (["-m", "mr_strut_hw.campaign", "--out", "{out}", "--tests", ",".join(CAMPAIGN_TESTS), "--jobs", "2",
                  "--quiet"], "bags", _complete_campaign, 10.0),
}


@pytest.fixture(scope="module")
def run_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("in") / "run.csv"
    assert main(["simulate", str(REF_BAG), "--out", str(path)]) == 0
    return path


def _caught_signals(pid: int) -> int:
    """The process's caught-signal mask (bit n-1 for signal n), 0 once it has gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    return next((int(ln.split()[1], 16) for ln in status.splitlines() if ln.startswith("SigCgt:")), 0)


def _wait_for_handler(p: subprocess.Popen, deadline_s: float = 60.0) -> None:
    """Until the command's own handler exists (it catches SIGTERM), or the process has ended."""
    end = time.monotonic() + deadline_s
    while p.poll() is None and not _caught_signals(p.pid) & (1 << (signal.SIGTERM - 1)):
        assert time.monotonic() < end, f"no signal handler in {p.args} after {deadline_s} s"
        time.sleep(0.001)


def _signals_at_drawn_moments(tmp_path: Path, run_csv: Path, seed: int) -> None:
    rng = random.Random(seed)
    procs = []
    for name, (argv, out_name, _check, typical_s) in CASES.items():
        for sig in (signal.SIGINT, signal.SIGTERM):
            d = tmp_path / f"{name}_{sig.name}"
            d.mkdir()
            shutil.copy(run_csv, d / "run.csv")
            cmd = [sys.executable] + [a.replace("{out}", out_name) for a in argv]
            p = subprocess.Popen(cmd, cwd=d, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 start_new_session=True)
            procs.append([name, sig, d, out_name, p, rng.uniform(0.0, 1.5 * typical_s)])
    for entry in procs:
        _wait_for_handler(entry[4])
        entry[5] += time.monotonic()
    pending = sorted(procs, key=lambda t: t[5])
    for _name, sig, _d, _o, p, when in pending:
        time.sleep(max(0.0, when - time.monotonic()))
        if p.poll() is None:
            # Ctrl-C in a terminal reaches the whole process group; `kill` the process alone
            if sig == signal.SIGINT:
                os.killpg(p.pid, sig)
            else:
                p.send_signal(sig)
    outcomes = []
    for name, sig, d, out_name, p, _when in procs:
        stdout, stderr = p.communicate(timeout=180)
        _argv, _out, check, _t = CASES[name]
        where = f"{name} {sig.name} (seed {seed}): rc {p.returncode}, stderr {stderr!r}"
        assert "Traceback" not in stderr and "Exception ignored" not in stderr, where
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        if p.returncode == 128 + sig:
            assert len(lines) == 1 and "interrupted" in lines[0], where
        else:
            assert p.returncode == 0, where
        # a file output's manifest beside it (hidden) is part of the output, never left alone
        left = sorted(x.name for x in d.iterdir() if not x.name.endswith(".mr-strut-output.json"))
        manifests = [x.name for x in d.iterdir() if x.name.endswith(".mr-strut-output.json")]
        assert manifests == ([f".{out_name}.mr-strut-output.json"] if out_name in left and (d / out_name).is_file()
                             else []), (where, manifests)
        if left == ["run.csv"]:
            assert p.returncode != 0, where
            outcomes.append(f"nothing ({p.returncode})")
        else:
            # the whole output, and not even a temporary beside it
            assert left == sorted(["run.csv", out_name]), (where, left)
            check(d / out_name)
            outcomes.append(f"complete ({p.returncode})")
    print(f"seed {seed}: {outcomes}")


@pytest.mark.parametrize("seed", SEEDS)
def test_signals_at_drawn_moments_leave_the_whole_output_or_nothing(tmp_path, run_csv, seed):
    _signals_at_drawn_moments(tmp_path, run_csv, seed)


@pytest.mark.full
def test_signals_soak_at_a_new_seed(tmp_path, run_csv):
    print(f"soak seed {SOAK_SEED} (MR_STRUT_SIGNAL_SEED={SOAK_SEED} reruns it)")
    _signals_at_drawn_moments(tmp_path, run_csv, SOAK_SEED)


def _children(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []


# after the first worker process appears: at once, and a little later, while the others are forked
# and run their initializer [s]
WORKER_START_OFFSETS_S = (0.0, 0.0, 0.0005, 0.002)


@pytest.mark.parametrize("offset_s", WORKER_START_OFFSETS_S)
def test_ctrl_c_while_campaign_workers_start_is_one_line_and_130(tmp_path, offset_s):
    """Ctrl-C reaches the whole process group: a worker still starting leaves it to the parent."""
    cmd = [sys.executable, "-m", "mr_strut_hw.campaign", "--out", "bags", "--tests", ",".join(CAMPAIGN_TESTS),
           "--jobs", "2", "--quiet"]
    p = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    end = time.monotonic() + 120.0
    while not _children(p.pid) and p.poll() is None:
        assert time.monotonic() < end, "campaign started no worker in 120 s"
        time.sleep(0.0002)
    deadline = time.monotonic() + offset_s
    while time.monotonic() < deadline:
        pass
    os.killpg(p.pid, signal.SIGINT)
    _out, stderr = p.communicate(timeout=120)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    where = f"offset {offset_s} s: rc {p.returncode}, stderr {stderr!r}"
    assert p.returncode == 130 and len(lines) == 1 and "interrupted (SIGINT)" in lines[0], where
    assert list(tmp_path.iterdir()) == [], where


def test_a_signal_while_the_output_is_renamed_in_waits_for_the_rename(tmp_path, monkeypatch, capsys, run_csv):
    from mr_strut_model import outputs

    real_rename = os.rename
    seen = []

    def rename_then_signal(src, dst):
        real_rename(src, dst)
        if Path(dst) == tmp_path / "nb" and not seen:
            seen.append(dst)
            os.kill(os.getpid(), signal.SIGTERM)  # lands inside the commit

    monkeypatch.setattr(outputs.os, "rename", rename_then_signal)
    rc = main(["simulate", str(run_csv), "--out", str(tmp_path / "nb")])
    err = capsys.readouterr().err
    assert seen and rc == 128 + signal.SIGTERM and "interrupted (SIGTERM)" in err
    _complete_bag(tmp_path / "nb")  # the rename was finished: the whole bag, not half
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nb"]


def test_an_interrupt_before_the_rename_leaves_nothing(tmp_path, monkeypatch, capsys, run_csv):
    from mr_strut_model import outputs

    def interrupted(*args, **kwargs):
        raise outputs.Interrupted(signal.SIGINT)

    monkeypatch.setattr(outputs.StagedDirectory, "commit", interrupted)
    rc = main(["simulate", str(run_csv), "--out", str(tmp_path / "nb")])
    err = capsys.readouterr().err
    assert rc == 130 and len(err.strip().splitlines()) == 1 and "interrupted (SIGINT)" in err
    assert list(tmp_path.iterdir()) == []
