"""`mr-strut report`: the paper's figures, the per-test interactive pages, the error map and the
diagnosis' ladder, written atomically; no panel without data."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from mr_strut_model.params import load_parameter_set
from mr_strut_model.workbench import demo, report
from mr_strut_model.workbench import report_html as H

EXPECTED = {"fig08_quasi_steady.png", "fig10_step_velocity.png", "fig11_gas.png", "fig12_13_sinusoid.png",
            "fig14_half_sine.png", "fig15_current_step.png", "ladder.png", "residual_map_baseline.png",
            "resid_baseline.png", "residual_map_final.png", "resid_final.png"}
CHANNELS = ("p_fluid", "p_gas", "force")


# one test of every kind the paper's figures need (the compact campaign has 20)
SUBSET = ("stationary", "quasi_steady_v0.03_i2", "quasi_steady_v0.1_i0", "quasi_steady_v0.4_i1",
          "step_velocity_v0.1_i0.5", "sinusoid_a25mm_f0.5_i0.5", "half_sine_a25mm_f3_i1", "current_step_v0.1_i0.5_to2")


def _runs():
    truth = demo.truth_parameters(["minor_loss"])
    planned = [r for r in demo.compact_campaign() if r.name in SUBSET]
    assert len(planned) == len(SUBSET)
    return truth, demo.synthesize(truth, planned, seed=5)


@pytest.fixture(scope="module")
def campaign():
    return _runs()


@pytest.fixture(scope="module")
def full_report(campaign, tmp_path_factory):
    """The report of the subset with the baseline and the truth (minor loss) as the ladder."""
    truth, runs = campaign
    out = tmp_path_factory.mktemp("full") / "rep"
    report.write_report(runs, out, models=[("baseline", load_parameter_set("identified")), ("+ minor_loss", truth)])
    return runs, out


def _page_figure(path):
    """The figure spec a test page hands to Plotly.newPlot."""
    text = path.read_text()
    m = re.search(r"^const fig = (\{.*\});$", text, re.M)
    assert m, f"{path.name}: no figure"
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_report_writes_every_figure_and_the_ladder(full_report):
    runs, out = full_report
    names = {p.name for p in out.iterdir()}
    assert EXPECTED <= names and {"index.html", "ladder.json", "figures.json", H.PLOTLY_JS} <= names
    page = (out / "index.html").read_text()
    for n in EXPECTED:
        assert f'src="{n}"' in page
        assert (out / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "+ minor_loss" in page and "Error ladder" in page and "Where the error is" in page
    # no temporary directory left behind
    assert [p.name for p in out.parent.iterdir()] == ["rep"]


def test_one_interactive_page_per_test_and_channel_linked_from_the_index(full_report):
    runs, out = full_report
    page = (out / "index.html").read_text()
    for r in runs:
        for c in CHANNELS:
            rel = H.page_name(r.name, c)
            assert (out / rel).is_file(), rel
            assert f"href='{rel}'" in page, rel
    text = (out / H.page_name(runs[0].name, "p_fluid")).read_text()
    assert f'src="../{H.PLOTLY_JS}"' in text and "http://" not in text and "https://" not in text


def test_no_figure_and_no_page_panel_without_data(full_report):
    """Every matplotlib axes of every PNG draws data (not only bands and zero lines), and every
    trace of every interactive page has points, decoded from the page itself."""
    runs, out = full_report
    drawn = json.loads((out / "figures.json").read_text())
    assert set(drawn["png"]) == EXPECTED
    for name, axes in drawn["png"].items():
        assert axes, name
        for ax in axes:
            assert ax["data_artists"] > 0, f"{name}: empty panel '{ax['title']}'"
    pages = sorted((out / "tests").glob("*.html"))
    assert len(pages) == len(runs) * len(CHANNELS)
    for p in pages:
        fig = _page_figure(p)
        axes_with_data = set()
        for tr in fig["data"]:
            y = H.decode_typed_array(tr["y"])
            x = H.decode_typed_array(tr["x"])
            assert y.size == x.size > 1 and np.isfinite(y).sum() > 1, f"{p.name}: empty trace {tr['name']}"
            assert y.size <= H.MAX_POINTS
            axes_with_data.add(tr["yaxis"])
        declared = {"y" if k == "yaxis" else "y" + k[5:] for k in fig["layout"] if k.startswith("yaxis")}
        assert declared == axes_with_data, f"{p.name}: axes without a trace {declared - axes_with_data}"
        names = [tr["name"] for tr in fig["data"]]
        assert "measured" in names and "baseline" in names and "+ minor_loss" in names
        assert "residual, baseline" in names and "residual, + minor_loss" in names


def test_resid_bars_are_drawn_above_their_band(campaign):
    """A white residual (the true model) has every cross-correlation bar inside the 99 % band: the
    band must lie beneath the bars, not over them."""
    from mr_strut_model.workbench import sensitivity as S

    truth, runs = campaign
    plt = report._plt()
    sel = [r for r in runs if r.kind in ("sinusoid", "half_sine")]
    preds = S.simulate(truth, sel)
    fig, axs = plt.subplots(2, 2)
    report.resid_panels(axs, sel, preds)
    for ax in fig.axes:
        bars = [p for p in ax.patches if p.get_gid() != report.GUIDE]
        bands = [p for p in ax.patches if p.get_gid() == report.GUIDE]
        assert len(bars) == 2 * report.RESID_LAGS + 1 or len(bars) == report.RESID_LAGS + 1
        assert bands and max(b.get_zorder() for b in bands) < min(b.get_zorder() for b in bars)
        assert report.axes_data_count(ax) == len(bars)
    plt.close(fig)


def test_an_axes_with_only_guides_counts_as_empty():
    plt = report._plt()
    fig, ax = plt.subplots()
    ax.axhspan(-1, 1, gid=report.GUIDE)
    ax.axhline(0, gid=report.GUIDE)
    ax.plot([0.5], [0.5], "-")  # a line through one point draws nothing
    assert report.axes_data_count(ax) == 0
    ax.plot([0.5], [0.5], "o")
    assert report.axes_data_count(ax) == 1
    plt.close(fig)


def test_thinning_keeps_extrema_and_size():
    rng = np.random.default_rng(0)
    y = rng.normal(size=100_000)
    y[31_337] = 50.0
    y[77_000] = -40.0
    idx = H.thin_indices(y, 2000)
    assert idx.size <= 2000 and np.all(np.diff(idx) > 0)
    assert 31_337 in idx and 77_000 in idx and idx[0] == 0 and idx[-1] == y.size - 1
    y[:500] = np.nan
    idx = H.thin_indices(y, 2000)
    assert np.isfinite(y[idx[idx >= 500]]).all()
    assert np.array_equal(H.thin_indices(np.arange(10.0), 2000), np.arange(10))


def test_report_ladder_numbers_match_the_models(full_report):
    runs, out = full_report
    lad = json.loads((out / "ladder.json").read_text())
    assert lad["source"] == "computed"
    assert max(lad["ladder"][1]["nrmse"].values()) < 0.02  # the true model leaves only noise
    assert lad["ladder"][0]["nrmse"]["p_fluid"] > 0.05
    page = (out / "index.html").read_text()
    cells = [float(v) for v in re.findall(r"data-nrmse='([^']+)'", page)]
    assert cells == pytest.approx([lad["ladder"][k]["nrmse"][c] for k in range(2) for c in CHANNELS], abs=1e-12)


def test_report_ladder_is_the_diagnosis_ladder(tmp_path):
    """The report's ladder table and ladder.json are the diagnosis result's ladder, and the
    figures' own predictions give the same campaign NRMSE (to 1e-9)."""
    from mr_strut_model.workbench import sensitivity as S
    from mr_strut_model.workbench.diagnose import diagnose, ladder_parameter_sets
    from mr_strut_model.workbench.scoring import campaign_nrmse

    # the holds relax with a gas heat transfer: the baseline the staged estimates give carries the
    # gas law's relaxation, which the ladder's effects and parameters must carry to the figures
    truth = demo.truth_parameters(["minor_loss", "gas_heat_transfer"],
                                  magnitudes={"gas_heat_transfer": {"tau_th_s": 0.5}})
    planned = [r for r in demo.compact_campaign()
               if r.name in SUBSET and r.kind in ("stationary", "quasi_steady", "half_sine", "sinusoid")]
    sel = demo.synthesize(truth, planned, seed=5)
    start = load_parameter_set("identified")
    # started from the campaign's staged estimates, as mr-strut diagnose runs it
    res = diagnose(sel, start, effects=["minor_loss", "seal_friction"], max_effects=1, base_nfev=12, refit_nfev=8,
                   polish_nfev=8, heldout=False, staged_start=True)
    assert len(res["ladder"]) >= 1
    out = tmp_path / "rep"
    report.write_report(sel, out, diagnosis=res, start=start)
    lad = json.loads((out / "ladder.json").read_text())
    assert lad["source"] == "diagnosis" and "differ" not in lad["note"]
    assert json.loads((out / "diagnose.json").read_text())["ladder"] == res["ladder"]
    assert [s["model"] for s in lad["ladder"]] == [s["model"] for s in res["ladder"]]
    for mine, theirs in zip(lad["ladder"], res["ladder"]):
        for c in CHANNELS:
            assert mine["nrmse"][c] == pytest.approx(theirs["nrmse"][c], abs=1e-9)
    page = (out / "index.html").read_text()
    cells = [float(v) for v in re.findall(r"data-nrmse='([^']+)'", page)]
    want = [s["nrmse"][c] for s in res["ladder"] for c in CHANNELS]
    assert np.max(np.abs(np.array(cells) - np.array(want))) <= 1e-9
    # the predictions the figures draw reproduce the diagnosis' numbers
    camp = S.Campaign.build(sel)
    assert "gas_heat_transfer" in res["ladder"][0]["effects"]
    for (label, ps), step in zip(ladder_parameter_sets(res, start), res["ladder"]):
        got = campaign_nrmse(camp.y, camp.stack(S.simulate(ps, camp.runs)), camp)
        for c in CHANNELS:
            assert got[c] == pytest.approx(step["nrmse"][c], abs=1e-9), (label, c)


def test_error_map_shares_add_up_to_the_ladder(campaign, full_report):
    from mr_strut_model.workbench import sensitivity as S

    truth, runs = campaign
    _, out = full_report
    lad = json.loads((out / "ladder.json").read_text())["ladder"]
    camp = S.Campaign.build(runs)
    stacks = [camp.stack(S.simulate(ps, camp.runs)) for ps in (load_parameter_set("identified"), truth)]
    emap = H.error_map(camp, stacks)
    for c in CHANNELS:
        for j in range(2):
            total = sum(rec["channels"][c][j]["share"] for rec in emap["tests"].values())
            want = (lad[j]["nrmse"][c] / lad[0]["nrmse"][c]) ** 2
            assert total == pytest.approx(want, rel=1e-6)
            assert sum(v[c][j] for v in emap["kinds"].values()) == pytest.approx(want, rel=1e-6)
            assert sum(v[c][j] for v in emap["bands"].values()) == pytest.approx(want, rel=1e-6)
    # the true model takes the error out of the half-sine's p_fluid
    hs = emap["tests"]["half_sine_a25mm_f3_i1"]["channels"]["p_fluid"]
    assert hs[1]["share"] < 0.5 * hs[0]["share"]


def test_report_replaces_only_its_own_earlier_report(campaign, tmp_path):
    from mr_strut_model import outputs

    truth, runs = campaign
    out = tmp_path / "rep"
    out.mkdir()
    (out / "stale.txt").write_text("not a report")
    runs = [r for r in runs if r.kind == "quasi_steady"]
    with pytest.raises(outputs.OutputError):
        report.write_report(runs, out, models=[("truth", truth)])
    assert [p.name for p in out.iterdir()] == ["stale.txt"]
    (out / "stale.txt").unlink()
    report.write_report(runs, out, models=[("truth", truth)])
    first = (out / "index.html").read_text()
    outputs.plan(out, "dir", force=True, owner=outputs.owned_by_marker("report"), command="report")
    try:
        report.write_report(runs, out, models=[("truth", truth), ("truth again", truth)])
    finally:
        outputs.forget_plans()
    assert (out / "index.html").read_text() != first and "truth again" in (out / "index.html").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_report_cli_no_fit_diagnosis_file_and_bad_input(campaign, tmp_path, capsys):
    from mr_strut_model.cli import main
    from mr_strut_model.workbench.diagnose import diagnose, load_runs

    truth, runs = campaign
    d = tmp_path / "runs"
    demo._write_csv_campaign([r for r in runs if r.kind in ("quasi_steady", "half_sine")], d)
    assert main(["report", str(d), "--out", str(tmp_path / "r"), "--no-fit", "--quiet",
                 "--effects", "minor_loss"]) == 0
    assert (tmp_path / "r" / "index.html").exists()
    # a diagnosis result given beside the runs is the report's ladder
    loaded = load_runs([str(d)])
    res = diagnose(loaded, load_parameter_set("identified"), effects=["minor_loss"], max_effects=1, base_nfev=8,
                   refit_nfev=6, polish_nfev=6, heldout=False)
    dj = tmp_path / "diag.json"
    dj.write_text(json.dumps(res))
    assert main(["report", str(d), str(dj), "--out", str(tmp_path / "r3"), "--quiet"]) == 0
    lad = json.loads((tmp_path / "r3" / "ladder.json").read_text())["ladder"]
    assert [s["nrmse"] for s in lad] == [s["nrmse"] for s in res["ladder"]]
    # ... and one made from other runs is refused, naming the file
    other = tmp_path / "other"
    demo._write_csv_campaign([r for r in runs if r.kind in ("sinusoid", "step_velocity")], other)
    capsys.readouterr()
    assert main(["report", str(other), str(dj), "--out", str(tmp_path / "r4"), "--quiet"]) == 2
    assert "diag.json" in capsys.readouterr().err and not (tmp_path / "r4").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.csv").write_text("time_s,displacement_m\n0,0\n")
    assert main(["report", str(bad), "--out", str(tmp_path / "r2"), "--no-fit", "--quiet"]) == 2
    assert not (tmp_path / "r2").exists()
    (tmp_path / "nodiag.json").write_text('{"candidates": []}')
    assert main(["report", str(d), str(tmp_path / "nodiag.json"), "--out", str(tmp_path / "r5"), "--quiet"]) == 2
    assert "not a diagnosis result" in capsys.readouterr().err
