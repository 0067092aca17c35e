"""Where independent jobs run (workbench/cluster.py): ``validate --fleet`` over several campaign
directories gives one result per campaign and a summary, the same numbers serially, in local
worker processes and on a Dask cluster; a Dask worker lost mid-run changes nothing; the diagnosis'
candidate refits on a Dask cluster give the diagnosis they give here."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from mr_strut_model.cli import main as cli_main
from mr_strut_model.excitation import paper_campaign
from mr_strut_model.io_csv import write_columns
from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench.cluster import Runner, make_runner
from mr_strut_model.workbench.identify import simulate_runs

COLUMNS = ("time_s", "displacement_m", "current_a", "velocity_m_s", "p_fluid_pa", "p_gas_pa", "force_n")
PICK = ("quasi_steady_v0.1_i1", "quasi_steady_v0.03_i0")
# a strut of the fleet differs from the paper's by these factors (its own truth) and its noise seed
STRUTS = {"strut_a": (1.00, 1), "strut_b": (1.10, 2), "strut_c": (0.92, 3)}


def _write_campaign(d, scale: float, seed: int) -> None:
    truth = load_parameter_set("identified")
    truth = truth.copy(mu_pa_s=truth.values["mu_pa_s"] * scale)
    runs = [r for r in paper_campaign() if r.name in PICK]
    preds = simulate_runs(truth, runs)
    rng = np.random.default_rng(seed)
    for r in runs:
        p = preds[r.name]
        cols = {"time_s": r.time_s, "displacement_m": r.displacement_m + rng.normal(0.0, 2e-6, r.n),
                "current_a": r.current_a + rng.normal(0.0, 2e-3, r.n), "velocity_m_s": r.velocity_m_s,
                "p_fluid_pa": p.p_fluid_pa + rng.normal(0.0, 5e3, r.n),
                "p_gas_pa": p.p_gas_pa + rng.normal(0.0, 5e3, r.n), "force_n": p.force_n + rng.normal(0.0, 10.0, r.n)}
        write_columns(d / f"{r.name}.csv", {c: cols[c] for c in COLUMNS})


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    for name, (scale, seed) in STRUTS.items():
        _write_campaign(root / name, scale, seed)
    return root


def _without_timing(obj):
    if isinstance(obj, dict):
        return {k: _without_timing(v) for k, v in obj.items() if k not in ("timing", "ran", "elapsed_s")}
    if isinstance(obj, list):
        return [_without_timing(v) for v in obj]
    return obj


def _same(a, b, where: str = "") -> None:
    """Equal, floats to 1e-12 (relative: a Dask worker's BLAS runs one thread, and sums in
    another order than this process's)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-300), where
    else:
        assert a == b, where


def _fleet_json(fleet, tmp_path, name: str, *extra: str) -> dict:
    out = tmp_path / f"{name}.json"
    paths = [str(fleet / n) for n in STRUTS]
    assert cli_main(["validate", *paths, "--fleet", "--json", str(out), "--quiet", *extra]) == 0
    return json.loads(out.read_text())


def _square(x: int) -> int:
    return x * x


def test_a_runner_returns_the_results_in_the_items_order():
    assert make_runner(jobs=1).kind == "serial"
    with make_runner(jobs=2, n_items=5) as r:
        assert r.kind == "processes" and r.map(_square, range(5)) == [0, 1, 4, 9, 16]
    assert Runner().map(divmod, [7, 9], shared=100) == [(14, 2), (11, 1)]


def test_fleet_gives_one_result_per_campaign_as_validate_gives_it_alone(fleet, tmp_path, capsys):
    par = _fleet_json(fleet, tmp_path, "par", "--jobs", "2")
    text = capsys.readouterr().out
    assert [row["path"] for row in par["summary"]] == [str(fleet / n) for n in STRUTS]
    assert [len(c["tests"]) for c in par["campaigns"]] == [2, 2, 2]
    assert "in 2 local worker processes" in text and "fleet: 3 campaigns" in text
    for n in STRUTS:
        assert f"== {fleet / n}" in text
    # a campaign's result in a worker process is what validate gives for it alone, here
    alone = tmp_path / "alone.json"
    assert cli_main(["validate", str(fleet / "strut_b"), "--json", str(alone), "--quiet"]) == 0
    one = json.loads(alone.read_text())
    assert _without_timing(one) == _without_timing(par["campaigns"][1])
    # the three struts' viscosities differ as their truths do
    mu = [c["parameters"]["mu_pa_s"] for c in par["campaigns"]]
    assert mu[1] > mu[0] > mu[2]


def test_an_unreachable_scheduler_is_one_line_and_exit_2(fleet, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("mr_strut_model.workbench.cluster.CONNECT_TIMEOUT_S", 2.0)
    out = tmp_path / "x.json"
    rc = cli_main(["validate", str(fleet / "strut_a"), str(fleet / "strut_b"), "--fleet", "--scheduler",
                   "tcp://127.0.0.1:9", "--json", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "tcp://127.0.0.1:9" in err[0] and not out.exists()


@pytest.fixture(scope="module")
def dask_cluster():  # started once for the module's Dask tests (about 5 s)
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       worker_dashboard_address=None)
    yield cluster
    cluster.close()


@pytest.mark.full
def test_fleet_on_a_dask_cluster_gives_the_local_numbers_even_when_a_worker_is_lost(fleet, tmp_path, dask_cluster):
    from distributed import Client

    local = _fleet_json(fleet, tmp_path, "local", "--jobs", "1")
    on_dask = _fleet_json(fleet, tmp_path, "dask", "--scheduler", dask_cluster.scheduler_address)
    _same(_without_timing(on_dask), _without_timing(local))
    assert on_dask["ran"] == f"on the Dask cluster at {dask_cluster.scheduler_address}"

    # a worker killed while it runs a campaign: its job runs again elsewhere, the result is the same
    killed: list[str] = []

    def kill_a_busy_worker() -> None:
        with Client(dask_cluster.scheduler_address, set_as_default=False) as c:
            pids = c.run(os.getpid)  # worker address -> its process
            end = time.monotonic() + 300.0
            while time.monotonic() < end and not killed:
                busy = [w for w, tasks in c.processing().items() if tasks]
                if busy:
                    os.kill(pids[busy[0]], signal.SIGKILL)
                    killed.append(busy[0])
                time.sleep(0.05)

    t = threading.Thread(target=kill_a_busy_worker)
    t.start()
    again = _fleet_json(fleet, tmp_path, "dask_lost", "--scheduler", dask_cluster.scheduler_address)
    t.join()
    assert killed, "no worker was busy to be killed"
    _same(_without_timing(again), _without_timing(local))


@pytest.mark.full
def test_the_diagnosis_refits_on_a_dask_cluster_give_the_local_diagnosis(fleet, tmp_path, dask_cluster):
    outs = {}
    for where, extra in (("here", ()), ("dask", ("--scheduler", dask_cluster.scheduler_address))):
        out = tmp_path / f"d_{where}.json"
        assert cli_main(["diagnose", str(fleet / "strut_a"), "--candidates", "minor_loss,fluid_inertia", "--json",
                         str(out), "--quiet", *extra]) == 0
        outs[where] = json.loads(out.read_text())
    for d in outs.values():
        d["settings"].pop("timing_s"), d["settings"].pop("elapsed_s")
    _same(outs["dask"], outs["here"])
