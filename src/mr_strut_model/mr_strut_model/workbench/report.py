"""``mr-strut report PATH... --out DIR``: where the model fails, as an HTML report.

``index.html`` shows, in this order: the error ladder (the diagnosis' ladder: its campaign NRMSE
per channel as effects are added, the same numbers as ``mr-strut diagnose --json``), where the
error is (each test kind, speed band and test's share of the baseline's squared error, per rung),
links to one interactive page per test and channel (``tests/<test>__<channel>.html``: measured vs
every rung over time with the residual beneath, see :mod:`.report_html`), then PNG figures
(matplotlib, Agg).  ``ladder.json`` holds the ladder at full precision, ``diagnose.json`` the
diagnosis result it comes from and ``figures.json`` what every figure and page draws.

The paper's figures are the templates (docs/model.md section 3): Fig 8 (quasi-steady mean pressure
drop vs velocity at each current), Fig 10 (step-velocity transient), Fig 11 (gas: stationary
pressure vs displacement and sinusoid gas pressure vs displacement), Figs 12-14 (pressure vs
displacement and vs velocity for sinusoids and the half-sine), Fig 15 (current step); then the
residual-vs-state maps (residual vs velocity, coloured by current), the resid-style panels
(residual autocorrelation and residual-velocity cross-correlation with 99 % bands) and the
error ladder.  Measured data in black, models in colour, one colour per rung of the ladder.

The page is written into a temporary directory beside DIR and renamed into place, so DIR is
either the old report or the complete new one, never half of one.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import outputs
from ..dataset import TestRun
from ..effects import names_of
from ..params import ParameterSet, load_parameter_set
from . import report_html as H
from . import sensitivity as S
from .progress import Progress

COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange")
MAX_POINTS = 4000
RESID_LAGS = 50
GUIDE = "guide"  # gid of reference artists (zero lines, 99 % bands): drawn, but not data
LADDER_TOLERANCE = 1e-6  # the figures' predictions must give the ladder's campaign NRMSE to this


def axes_data_count(ax) -> int:
    """Number of data artists an axes draws (lines with finite points, bars of nonzero height,
    scatter points, images); reference artists (gid GUIDE) do not count."""
    n = 0
    for ln in ax.get_lines():
        if ln.get_gid() == GUIDE or not ln.get_visible():
            continue
        x, y = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
        finite = int(np.count_nonzero(np.isfinite(x) & np.isfinite(y))) if x.size == y.size else 0
        marker = ln.get_marker() not in (None, "", "None", " ")
        line = ln.get_linestyle() not in ("None", "", " ")
        if (marker and finite >= 1) or (line and finite >= 2):  # a line through one point draws nothing
            n += 1
    for p in ax.patches:
        if p.get_gid() == GUIDE or not p.get_visible():
            continue
        h = getattr(p, "get_height", None)
        if h is not None and math.isfinite(float(h())) and float(h()) != 0.0:
            n += 1
    for c in ax.collections:
        if c.get_gid() == GUIDE or not c.get_visible():
            continue
        off = c.get_offsets()
        if (off is not None and len(off)) or len(c.get_paths()):
            n += 1
    return n + len(ax.images)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _kind(r: TestRun) -> str:
    return r.kind or str(r.meta.get("test_kind", ""))


def _thin(n: int) -> slice:
    return slice(None, None, max(1, n // MAX_POINTS))


def _qs_mean_dp(r: TestRun, dp: np.ndarray) -> tuple[float, float, float] | None:
    """(speed, current, mean dP over the second half of the constant-velocity part) - Fig 8."""
    v = r.velocity_m_s
    vmax = float(np.max(v))
    if vmax <= 0:
        return None
    cruise = np.nonzero(v > 0.98 * vmax)[0]
    if cruise.size < 4:
        return None
    half = cruise[cruise.size // 2:]
    return vmax, float(np.median(r.current_a[half])), float(np.mean(dp[half]))


def fig8(ax, runs, models) -> bool:
    qs = [r for r in runs if _kind(r) == "quasi_steady"]
    if not qs:
        return False
    pts_m = [_qs_mean_dp(r, r.p_fluid_pa - r.p_gas_pa) for r in qs]
    cur = sorted({round(p[1], 2) for p in pts_m if p})
    markers = "osd^v<>"
    for ci, i in enumerate(cur):
        sel = [(p, r) for p, r in zip(pts_m, qs) if p and round(p[1], 2) == i]
        sel.sort(key=lambda t: t[0][0])
        ax.plot([p[0] for p, _ in sel], [p[2] / 1e6 for p, _ in sel], "k" + markers[ci % 7], mfc="none",
                label=f"measured {i:g} A")
        for k, (label, preds) in enumerate(models):
            mp = [_qs_mean_dp(r, preds[r.name].p_fluid_pa - preds[r.name].p_gas_pa) for _, r in sel]
            ax.plot([p[0] for p in mp if p], [p[2] / 1e6 for p in mp if p], "-", marker=".", color=COLOURS[k % 5],
                    label=label if ci == 0 else None)
    ax.set_xlabel("velocity [m/s]")
    ax.set_ylabel("mean pressure drop P2 - P1 [MPa]")
    ax.set_title("Fig 8: quasi-steady pressure drop")
    return True


def _time_plot(ax, runs, models, kind, title, channel="p_fluid") -> bool:
    sel = [r for r in runs if _kind(r) == kind]
    if not sel:
        return False
    for j, r in enumerate(sel[:2]):
        s = _thin(r.n)
        ax.plot(r.time_s[s], r.channel(channel)[s] / 1e6, "k", lw=0.8, label="measured" if j == 0 else None)
        for k, (label, preds) in enumerate(models):
            ax.plot(r.time_s[s], preds[r.name].channel(channel)[s] / 1e6, color=COLOURS[k % 5], lw=0.8,
                    label=label if j == 0 else None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{channel}_pa [MPa]")
    ax.set_title(title)
    return True


def fig11(axs, runs, models) -> bool:
    st = [r for r in runs if _kind(r) == "stationary"]
    sn = [r for r in runs if _kind(r) == "sinusoid"]
    if not st and not sn:
        return False
    for r in st[:1]:
        hold = np.abs(r.velocity_m_s) < 1e-6
        s = _thin(int(hold.sum()))
        axs[0].plot(r.displacement_m[hold][s] * 1e3, r.p_gas_pa[hold][s] / 1e6, "k.", ms=2, label="measured")
        for k, (label, preds) in enumerate(models):
            axs[0].plot(r.displacement_m[hold][s] * 1e3, preds[r.name].p_gas_pa[hold][s] / 1e6, ".",
                        color=COLOURS[k % 5], ms=2, label=label)
    axs[0].set_title("Fig 11a: stationary gas pressure")
    if not st:
        axs[0].remove()
    if not sn:
        axs[1].remove()
    for r in sn[:1]:
        s = _thin(r.n)
        axs[1].plot(r.displacement_m[s] * 1e3, r.p_gas_pa[s] / 1e6, "k", lw=0.8, label="measured")
        for k, (label, preds) in enumerate(models):
            axs[1].plot(r.displacement_m[s] * 1e3, preds[r.name].p_gas_pa[s] / 1e6, color=COLOURS[k % 5], lw=0.8,
                        label=label)
        axs[1].set_title(f"Fig 11b: gas pressure, {r.name}")
    for a in axs:
        a.set_xlabel("displacement [mm]")
        a.set_ylabel("p_gas_pa [MPa]")
    return True


def fig12_14(axs, runs, models, kind) -> bool:
    sel = [r for r in runs if _kind(r) == kind]
    if not sel:
        return False
    r = max(sel, key=lambda q: float(np.max(q.current_a)) if kind == "half_sine" else -float(np.max(q.current_a)))
    s = _thin(r.n)
    for ax, xv, xl in ((axs[0], r.displacement_m * 1e3, "displacement [mm]"),
                       (axs[1], r.velocity_m_s, "velocity [m/s]")):
        ax.plot(xv[s], r.p_fluid_pa[s] / 1e6, "k", lw=0.8, label="measured")
        for k, (label, preds) in enumerate(models):
            ax.plot(xv[s], preds[r.name].p_fluid_pa[s] / 1e6, color=COLOURS[k % 5], lw=0.8, label=label)
        ax.set_xlabel(xl)
        ax.set_ylabel("p_fluid_pa [MPa]")
        ax.set_title(f"{'Figs 12-13' if kind == 'sinusoid' else 'Fig 14'}: {r.name}")
    return True


def residual_maps(axs, runs, preds) -> None:
    from .metrics import residual

    for ax, ch, unit in ((axs[0], "p_fluid", 1e3), (axs[1], "force", 1.0)):
        xs, ys, cs = [], [], []
        for r in runs:
            if r.channel(ch) is None:
                continue
            s = slice(None, None, max(1, r.n // 400))
            xs.append(r.velocity_m_s[s])
            ys.append(residual(r.channel(ch), preds[r.name].channel(ch))[s] / unit)
            cs.append(r.current_a[s])
        if not xs:  # the campaign lacks the channel: no panel rather than an empty one
            ax.remove()
            continue
        sc = ax.scatter(np.concatenate(xs), np.concatenate(ys), c=np.concatenate(cs), s=3, cmap="viridis")
        ax.set_xlabel("velocity [m/s]")
        ax.set_ylabel(f"residual {ch} [{'kPa' if unit == 1e3 else 'N'}]")
        ax.set_title(f"residual vs state ({ch}), colour = current [A]")
        ax.axhline(0, color="k", lw=0.5, gid=GUIDE)
        ax.figure.colorbar(sc, ax=ax)


def resid_panels(axs, runs, preds) -> None:
    from .metrics import resid_analysis, residual

    for col, ch in enumerate(("p_fluid", "force")):
        es, us = [], []
        for r in runs:
            if r.channel(ch) is None or _kind(r) not in ("sinusoid", "half_sine", "quasi_steady"):
                continue
            k = max(1, int(round(r.rate_hz / 1000.0)))
            es.append(residual(r.channel(ch), preds[r.name].channel(ch))[::k])
            us.append(r.velocity_m_s[::k])
        if not es:  # no dynamic test measured the channel: no panels rather than empty ones
            axs[0, col].remove()
            axs[1, col].remove()
            continue
        e = np.concatenate(es)
        u = np.concatenate(us)
        res = resid_analysis(e, {"velocity_m_s": u}, RESID_LAGS)
        acf = np.asarray(res["acf"])
        # the 99 % band goes beneath the bars: a white residual's bars all lie inside it
        axs[0, col].axhspan(-res["band"], res["band"], color="0.85", zorder=0, gid=GUIDE)
        axs[0, col].bar(np.arange(acf.size), acf, color="tab:blue", zorder=2)
        axs[0, col].set_title(f"residual autocorrelation, {ch} (1 kHz)")
        axs[0, col].set_xlabel("lag [samples]")
        xc = np.asarray(res["xcf"]["velocity_m_s"])
        lags = np.arange(xc.size) - (xc.size - 1) // 2
        b = res["xcf_band"]["velocity_m_s"]
        axs[1, col].axhspan(-b, b, color="0.85", zorder=0, gid=GUIDE)
        axs[1, col].bar(lags, xc, color="tab:red", zorder=2)
        axs[1, col].set_title(f"cross-correlation residual {ch} - velocity")
        axs[1, col].set_xlabel("lag [samples]")


def ladder_figure(ax, ladder: list[tuple[str, dict]]) -> None:
    chans = ("p_fluid", "p_gas", "force")
    w = 0.8 / max(1, len(ladder))
    for k, (label, nr) in enumerate(ladder):
        vals = [nr.get(c) or 0.0 for c in chans]
        ax.bar(np.arange(3) + k * w, vals, w, label=label, color=COLOURS[k % 5])
    ax.set_xticks(np.arange(3) + 0.4 - w / 2)
    ax.set_xticklabels(chans)
    ax.set_ylabel("campaign NRMSE")
    ax.set_yscale("log")
    ax.set_title("error ladder")
    ax.legend(fontsize=7)


def campaign_ladder(camp: S.Campaign, preds_all: Sequence[tuple[str, dict]], stacks: Sequence[np.ndarray],
                    diagnosis: dict | None) -> tuple[list[tuple[str, dict]], str, float]:
    """The report's error ladder and a note on where its numbers come from.

    With a diagnosis result, its ``ladder`` as it stands (the numbers ``mr-strut diagnose --json``
    gives for the same campaign); otherwise each model's campaign NRMSE by the diagnosis'
    definition (``scoring.campaign_nrmse`` on the campaign's evaluation samples).  With a
    diagnosis the figures' own predictions are checked against its numbers, and a difference is
    said on the page rather than shown as agreement.  Returns (ladder, note, largest difference)."""
    from .scoring import campaign_nrmse

    computed = [(label, campaign_nrmse(camp.y, yh, camp)) for (label, _), yh in zip(preds_all, stacks)]
    steps = (diagnosis or {}).get("ladder") or []
    if not steps:
        return computed, "campaign NRMSE of each model, computed here as the diagnosis computes it", 0.0
    ladder = [(str(st["model"]), dict(st["nrmse"])) for st in steps][:len(preds_all)]
    worst = 0.0
    for (_, given), (_, mine) in zip(ladder, computed):
        for c, v in given.items():
            if v is not None and mine.get(c) is not None:
                worst = max(worst, abs(float(v) - float(mine[c])))
    note = "the diagnosis' ladder (the numbers of mr-strut diagnose --json for this campaign)"
    if worst > LADDER_TOLERANCE:
        note += (f"; the figures' predictions differ from it by up to {worst:.3g} in campaign NRMSE "
                 "(the models were given separately from the diagnosis)")
    return ladder, note, worst


def _ladder_rows(ladder: Sequence[tuple[str, dict]], channels: Sequence[str]) -> str:
    """Rows of the ladder table: NRMSE (fit %) per channel and the change from the rung above."""
    rows = []
    for k, (lab, nr) in enumerate(ladder):
        cells = []
        for c in channels:
            v = nr.get(c)
            if v is None:
                cells.append("<td>-</td><td></td>")
                continue
            prev = ladder[k - 1][1].get(c) if k > 0 else None
            change = f"{100.0 * (v - prev) / prev:+.0f} %" if prev else ""
            cells.append(f"<td data-nrmse='{float(v)!r}'>{v:.4f} ({100.0 * (1.0 - v):.1f} %)</td><td>{change}</td>")
        rows.append(f"<tr><td>{html.escape(lab)}</td>{''.join(cells)}</tr>")
    return "".join(rows)


def index_page(runs: Sequence[TestRun], camp: S.Campaign, ladder: Sequence[tuple[str, dict]], ladder_note: str,
               emap: dict, pages: dict[str, dict[str, str]], figs: Sequence[tuple[str, str]],
               diagnosis: dict | None, t_sim: float) -> str:
    """The report's index: the ladder, where the error is (tests, kinds, speed bands), the
    diagnosis, links to every test's interactive pages, then the paper-style figures."""
    from .diagnose import format_result

    chans = list(camp.channels)
    labels = [lab for lab, _ in ladder]
    head = "".join(f"<th>{c} NRMSE (fit)</th><th>change</th>" for c in chans)
    t_tests, t_kinds, t_bands = H.error_map_html(emap, labels, chans, pages)
    diag_html = diag_link = ""
    if diagnosis:
        diag_html = f"<h2>Diagnosis</h2><pre>{html.escape(format_result(diagnosis))}</pre>"
        diag_link = " The diagnosis result: <a href='diagnose.json'>diagnose.json</a>."
    links = "".join(f"<li>{html.escape(name)}: " + " ".join(f"<a href='{u}'>{c}</a>" for c, u in per.items())
                    + "</li>" for name, per in pages.items())
    body = "".join(f'<figure><img src="{n}" alt="{html.escape(c)}"><figcaption>{c}</figcaption></figure>'
                   for n, c in figs if n != "ladder.png")
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>MR strut workbench report</title>
<style>body{{font-family:sans-serif;max-width:1400px;margin:auto;padding:0 12px}} img{{max-width:100%}}
table{{border-collapse:collapse;margin:4px 0}} td,th{{border:1px solid #bbb;padding:2px 6px;font-size:13px}}
.row{{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}} .emap td{{text-align:right}}
.emap td:first-child,.emap td:nth-child(2){{text-align:left}} .note{{color:#555;font-size:13px}}</style></head><body>
<h1>MR strut workbench report</h1>
<p>{len(runs)} tests, {sum(r.duration_s for r in runs):.1f} s of data; {len(ladder)} models simulated in {t_sim:.1f} s.
Campaign NRMSE = ||y - yhat|| / ||y - mean(y)|| per channel, pooled over the campaign's evaluation samples
(about {S.CAMPAIGN_EVAL_RATE_HZ:g} Hz; samples at a transducer's range end left out); fit % = 100 (1 - NRMSE).</p>
<div class="row"><div>
<h2>Error ladder</h2><table id="ladder"><tr><th>model</th>{head}</tr>{_ladder_rows(ladder, chans)}</table>
<p class="note">Numbers: {html.escape(ladder_note)}.{diag_link}</p></div>
<figure><img src="ladder.png" alt="error ladder" style="max-width:520px"></figure></div>
<h2>Where the error is</h2>
<p class="note">Each cell: the group's squared error as a percentage of the baseline's campaign squared error in
that channel (shaded up to 50 %). The baseline's column adds up to 100 %, a later model's to the share of the
baseline's error it leaves, (its NRMSE / the baseline's)&sup2;: a row shows where the error is and what each added
effect does to it. Hover a test's cell for its RMS residual and fit; click it for its measured vs model page.</p>
<div class="row">{t_kinds}{t_bands}</div>
{t_tests}
{diag_html}
<h2>Measured vs model, per test and channel (interactive)</h2><ul>{links}</ul>
<h2>Figures</h2>{body}
</body></html>
"""


def write_report(runs: Sequence[TestRun], out: str | Path, models: Sequence[tuple[str, ParameterSet]] | None = None,
                 diagnosis: dict | None = None, start: ParameterSet | None = None, quiet: bool = True,
                 strict: bool = False, source: str | None = None) -> Path:
    """Write DIR/index.html, the PNG figures and the per-test pages for the runs; returns DIR.

    With ``diagnosis`` (a diagnosis result) the ladder is its ladder and the models are its
    fitted models (on top of ``start``); else ``models`` (label, parameters), first to last rung.
    ``strict``: refuse (DataError naming ``source``) a diagnosis whose ladder the runs do not
    reproduce, e.g. one made from another campaign."""
    from .diagnose import ladder_parameter_sets

    plt = _plt()
    out = Path(out)
    if models is None:
        models = ladder_parameter_sets(diagnosis, start) if diagnosis else [("model", start or load_parameter_set())]
    models = list(models)[:5]
    t0 = time.perf_counter()
    # the diagnosis' prediction path: the campaign as it evaluates it (model inputs, evaluation
    # samples, samples at a transducer's range end left out), so the figures show the models the
    # ladder's numbers describe
    camp = S.Campaign.build(runs)
    evaluated = {r.name for r in camp.runs}
    runs = [r for r in runs if r.name in evaluated]
    preds_all = [(label, S.simulate(ps, camp.runs)) for label, ps in models]
    stacks = [camp.stack(p) for _, p in preds_all]
    ladder, ladder_note, worst = campaign_ladder(camp, preds_all, stacks, diagnosis)
    t_sim = time.perf_counter() - t0
    if strict and worst > LADDER_TOLERANCE:
        from ..io_csv import DataError

        raise DataError(f"{source or 'diagnosis'}: its ladder is not these runs' (the campaign NRMSE of its models "
                        f"differs by up to {worst:.3g} here): give the runs it was made from")
    # overlays show the first and the last rung: the baseline and the final model
    shown = [preds_all[0]] + ([preds_all[-1]] if len(preds_all) > 1 else [])
    # a new directory beside the target, moved into place complete (outputs.py: never over an
    # input or another directory; with --force only over an earlier report, by its marker)
    stage = outputs.stage_directory(out, marker="report", command="report")
    tmp = stage.path
    figs: list[tuple[str, str]] = []
    drawn: dict[str, list[dict]] = {}  # per PNG, per axes: its title and number of data artists

    def save(fig, name: str, caption: str) -> None:
        for ax in fig.axes:
            if ax.get_legend_handles_labels()[0] and ax.get_legend() is None:
                ax.legend(fontsize=7)
        drawn[name] = [{"title": ax.get_title() or ax.get_ylabel(), "data_artists": axes_data_count(ax)}
                       for ax in fig.axes]
        fig.tight_layout()
        fig.savefig(tmp / name, dpi=90)
        plt.close(fig)
        figs.append((name, caption))

    fig, ax = plt.subplots(figsize=(7, 4.5))
    if fig8(ax, runs, shown):
        save(fig, "fig08_quasi_steady.png",
             "Quasi-steady mean pressure drop vs velocity at each current (paper Fig 8).")
    else:
        plt.close(fig)
    for kind, name, title in (("step_velocity", "fig10_step_velocity.png", "Fig 10: step velocity"),
                              ("current_step", "fig15_current_step.png", "Fig 15: current step")):
        fig, ax = plt.subplots(figsize=(7, 4))
        if _time_plot(ax, runs, shown, kind, title):
            save(fig, name, title)
        else:
            plt.close(fig)
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    if fig11(axs, runs, shown):
        save(fig, "fig11_gas.png", "Gas pressure vs displacement: stationary holds and a sinusoid (paper Fig 11).")
    else:
        plt.close(fig)
    for kind, name, cap in (("sinusoid", "fig12_13_sinusoid.png", "Sinusoid: pressure vs displacement and velocity "
                             "(paper Figs 12-13)."),
                            ("half_sine", "fig14_half_sine.png", "Half-sine 3 Hz: pressure vs displacement and "
                             "velocity (paper Fig 14).")):
        fig, axs = plt.subplots(1, 2, figsize=(11, 4))
        if fig12_14(axs, runs, shown, kind):
            save(fig, name, cap)
        else:
            plt.close(fig)
    for label, preds in shown:
        tag = "baseline" if preds is shown[0][1] else "final"
        fig, axs = plt.subplots(1, 2, figsize=(12, 4))
        residual_maps(axs, runs, preds)
        save(fig, f"residual_map_{tag}.png", f"Residual vs velocity, coloured by current: {html.escape(label)}.")
        fig, axs = plt.subplots(2, 2, figsize=(11, 6))
        resid_panels(axs, runs, preds)
        save(fig, f"resid_{tag}.png", f"Residual whiteness and residual-velocity cross-correlation with 99 % bands "
             f"(MATLAB resid): {html.escape(label)}.")
    fig, ax = plt.subplots(figsize=(7, 4))
    ladder_figure(ax, ladder)
    save(fig, "ladder.png", "Error ladder: campaign NRMSE per channel as effects are added.")
    # per test: measured vs every rung over time, the residual beneath (interactive pages)
    rungs = [H.Rung(label, preds, nr) for (label, preds), (_, nr) in zip(preds_all, ladder)]
    emap = H.error_map(camp, stacks)
    per_test = {name: {lab: {c: {"nrmse": rec["channels"][c][j]["nrmse"]} for c in camp.channels}
                       for j, lab in enumerate(r.label for r in rungs)}
                for name, rec in emap["tests"].items()}
    (tmp / "tests").mkdir()
    H.write_plotly_library(tmp)
    pages: dict[str, dict[str, str]] = {}  # test -> channel -> page
    traces: dict[str, list[dict]] = {}
    by_name = {r.name: r for r in runs}
    names = [r.name for r in camp.runs]
    for k, r in enumerate(camp.runs):
        measured = by_name[r.name]
        pages[r.name] = {c: H.page_name(r.name, c) for c in camp.channels}
        for c in camp.channels:
            n_clip = int(S.clipped(measured.channel(c)).sum())
            fig = H.compare_figure(r, measured, rungs, [c], per_test.get(r.name, {}))
            traces[pages[r.name][c]] = H.figure_traces(fig)
            links = [("index", "../index.html")]
            links += [(f"{o}", "../" + H.page_name(r.name, o)) for o in camp.channels if o != c]
            if k > 0:
                links.append((f"previous test: {names[k - 1]}", "../" + H.page_name(names[k - 1], c)))
            if k + 1 < len(names):
                links.append((f"next test: {names[k + 1]}", "../" + H.page_name(names[k + 1], c)))
            nav = " ".join(f"<a href='{u}'>{html.escape(t)}</a>" for t, u in links)
            notes = [f"{n_clip} samples at the transducer's range end: the residual there is censored (the "
                     "reading says only 'at or beyond the limit') and the statistics leave them out"] if n_clip else []
            H.write_compare_page(tmp / pages[r.name][c], fig,
                              f"{r.name} ({_kind(r) or 'test'}), {c}: measured vs model", nav, notes)
    if diagnosis:  # the result the ladder is, beside it (mr-strut report DIR/diagnose.json ... reads it back)
        (tmp / "diagnose.json").write_text(json.dumps(diagnosis, indent=2) + "\n")
    (tmp / "ladder.json").write_text(H.dump_json({
        "source": "diagnosis" if (diagnosis or {}).get("ladder") else "computed", "note": ladder_note,
        "ladder": [{"model": lab, "nrmse": nr} for lab, nr in ladder]}) + "\n")
    (tmp / "figures.json").write_text(H.dump_json({"png": drawn, "pages": traces}) + "\n")
    page = index_page(runs, camp, ladder, ladder_note, emap, pages, figs, diagnosis, t_sim)
    (tmp / "index.html").write_text(page)
    stage.commit()
    if not quiet:
        print(f"report: {len(figs)} figures in {time.perf_counter() - t0:.1f} s -> {out / 'index.html'}")
    return out


def read_diagnosis(path: str | Path) -> dict:
    """A diagnosis result (``mr-strut diagnose --json``, a demo's ``diagnose.json``) as the report
    takes it; DataError naming the file when it is not one."""
    from ..io_csv import DataError

    try:
        res = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeError, ValueError) as exc:
        raise DataError(f"{path}: not a readable diagnosis result ({exc})") from None
    steps = res.get("ladder") if isinstance(res, dict) else None
    if not isinstance(steps, list) or not steps or not all(
            isinstance(st, dict) and {"model", "effects", "nrmse", "parameters"} <= set(st) for st in steps):
        raise DataError(f"{path}: not a diagnosis result (no 'ladder' of models with 'effects', 'nrmse' and "
                        "'parameters'; mr-strut diagnose --json writes one)")
    why = _diagnosis_fault(res)
    if why is None:
        from .diagnose import format_result

        try:  # what the report prints of it: any other fault of its form shows here, named
            format_result(res)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            why = f"{type(exc).__name__}: {exc}"
    if why is not None:
        raise DataError(f"{path}: not a diagnosis result as mr-strut diagnose --json writes it ({why})")
    return res


def _diagnosis_fault(res: dict) -> str | None:
    """What is wrong with the form of a diagnosis result's keys the report reads (docs/formats.md),
    or None."""
    for k, st in enumerate(res["ladder"]):
        if not isinstance(st["effects"], list) or not all(isinstance(e, str) for e in st["effects"]):
            return f"ladder[{k}].effects is not a list of effect names"
        if not isinstance(st["parameters"], dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in st["parameters"].values()):
            return f"ladder[{k}].parameters is not an object of name: number"
        if not isinstance(st["nrmse"], dict):
            return f"ladder[{k}].nrmse is not an object keyed by channel"
    verdict = res.get("verdict")
    if not isinstance(verdict, dict):
        return f"'verdict' is {type(verdict).__name__}, not an object with 'missing' and 'ambiguous'"
    missing = verdict.get("missing")
    if not isinstance(missing, list) or not all(isinstance(e, str) for e in missing):
        return "verdict.missing is not a list of effect names"
    for key in ("ambiguous", "unexplained", "likely_proxies", "clues"):
        if key in verdict and not isinstance(verdict[key], list):
            return f"verdict.{key} is not a list"
    for key in ("candidates", "untestable", "skipped"):
        if key in res and not (isinstance(res[key], list) and all(isinstance(c, dict) for c in res[key])):
            return f"'{key}' is not a list of objects"
    if not isinstance(res.get("candidates"), list):
        return "no 'candidates' list"
    settings = res.get("settings", {})
    if not isinstance(settings, dict) or not isinstance(settings.get("stationary", {}), dict):
        return "'settings' is not an object (with 'stationary' an object)"
    return None


def main(args: argparse.Namespace) -> int:
    """``mr-strut report PATH... --out DIR``: the runs' report with the diagnosis' ladder.

    The ladder is a diagnosis' result: the one given among the paths (a ``.json`` file written by
    ``mr-strut diagnose --json`` for the same runs), else the diagnosis this command runs, exactly
    as ``mr-strut diagnose`` with the same arguments would.  ``--no-fit``: the given parameters
    alone, no fitting."""
    from ..io_csv import DataError
    from .diagnose import diagnose, load_runs
    from .loading import check_inputs

    paths = [p for p in args.paths if not str(p).lower().endswith(".json")]
    given = [p for p in args.paths if str(p).lower().endswith(".json")]
    if len(given) > 1:
        raise DataError(f"{given[1]}: one diagnosis result at a time ({given[0]} is the first)")
    if not paths:
        raise DataError(f"{given[0]}: a diagnosis result needs the runs it was made from beside it")
    runs = load_runs(paths, bool(getattr(args, "raw_displacement", False)))
    start = load_parameter_set(args.params, names_of(getattr(args, "effects", "")))
    check_inputs(runs, start)
    quiet = bool(getattr(args, "quiet", False))
    diagnosis: dict | None = None
    models: list[tuple[str, ParameterSet]] | None = None
    if getattr(args, "no_fit", False):
        models = [("given parameters", start)]
    elif given:
        diagnosis = read_diagnosis(given[0])
    else:
        # exactly as mr-strut diagnose runs it, so the ladder is the one diagnose --json gives
        diagnosis = diagnose(runs, start, progress=None if quiet else Progress(quiet=False), staged_start=True)
    write_report(runs, args.out, models=models, diagnosis=diagnosis, start=start, quiet=quiet,
                 strict=bool(given), source=str(given[0]) if given else None)
    print(f"report: {Path(args.out) / 'index.html'}")
    return 0


__all__ = ["write_report", "read_diagnosis", "main", "axes_data_count", "campaign_ladder"]
