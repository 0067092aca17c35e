"""``mr-strut report PATH... --out DIR``: an HTML page with PNG figures (matplotlib, Agg).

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
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import outputs
from ..dataset import TestRun
from ..params import ParameterSet, load_parameter_set
from . import sensitivity as S

COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange")
MAX_POINTS = 4000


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
            ax.plot([p[0] for p in mp if p], [p[2] / 1e6 for p in mp if p], "-", color=COLOURS[k % 5],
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
        if not xs:
            continue
        sc = ax.scatter(np.concatenate(xs), np.concatenate(ys), c=np.concatenate(cs), s=3, cmap="viridis")
        ax.set_xlabel("velocity [m/s]")
        ax.set_ylabel(f"residual {ch} [{'kPa' if unit == 1e3 else 'N'}]")
        ax.set_title(f"residual vs state ({ch}), colour = current [A]")
        ax.axhline(0, color="k", lw=0.5)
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
        if not es:
            continue
        e = np.concatenate(es)
        u = np.concatenate(us)
        res = resid_analysis(e, {"velocity_m_s": u}, 50)
        acf = np.asarray(res["acf"])
        axs[0, col].bar(np.arange(acf.size), acf, color="tab:blue")
        axs[0, col].axhspan(-res["band"], res["band"], color="0.8")
        axs[0, col].set_title(f"residual autocorrelation, {ch} (1 kHz)")
        axs[0, col].set_xlabel("lag [samples]")
        xc = np.asarray(res["xcf"]["velocity_m_s"])
        lags = np.arange(-50, 51)
        axs[1, col].bar(lags, xc, color="tab:red")
        b = res["xcf_band"]["velocity_m_s"]
        axs[1, col].axhspan(-b, b, color="0.8")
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


def _campaign_nrmse(runs: Sequence[TestRun], preds: dict) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for ch in ("p_fluid", "p_gas", "force"):
        ys = [r.channel(ch) for r in runs if r.channel(ch) is not None]
        if not ys:
            out[ch] = None
            continue
        y = np.concatenate(ys)
        yh = np.concatenate([preds[r.name].channel(ch) for r in runs if r.channel(ch) is not None])
        den = float(np.linalg.norm(y - y.mean()))
        out[ch] = float(np.linalg.norm(y - yh) / den) if den > 0 else None
    return out


def write_report(runs: Sequence[TestRun], out: str | Path, models: Sequence[tuple[str, ParameterSet]] | None = None,
                 diagnosis: dict | None = None, start: ParameterSet | None = None, quiet: bool = True) -> Path:
    """Write DIR/index.html + PNGs for the runs and the ladder of models; returns DIR."""
    from .diagnose import format_result, ladder_parameter_sets

    plt = _plt()
    out = Path(out)
    if models is None:
        models = ladder_parameter_sets(diagnosis, start) if diagnosis else [("model", start or load_parameter_set())]
    models = list(models)[:5]
    t0 = time.perf_counter()
    preds_all = [(label, S.simulate(ps, runs)) for label, ps in models]
    t_sim = time.perf_counter() - t0
    ladder = [(label, _campaign_nrmse(runs, p)) for label, p in preds_all]
    # overlays show the first and the last rung: the baseline and the final model
    shown = [preds_all[0]] + ([preds_all[-1]] if len(preds_all) > 1 else [])
    # a new directory beside the target, moved into place complete (outputs.py: never over an
    # input or another directory; with --force only over an earlier report, by its marker)
    stage = outputs.stage_directory(out, marker="report", command="report")
    tmp = stage.path
    figs: list[tuple[str, str]] = []

    def save(fig, name: str, caption: str) -> None:
        for ax in fig.axes:
            if ax.get_legend_handles_labels()[0] and ax.get_legend() is None:
                ax.legend(fontsize=7)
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
    rows = "".join(
        f"<tr><td>{html.escape(lab)}</td>" + "".join(
            f"<td>{nr[c]:.4f}</td>" if nr.get(c) is not None else "<td>-</td>" for c in ("p_fluid", "p_gas", "force"))
        + "</tr>" for lab, nr in ladder)
    diag_html = ""
    if diagnosis:
        diag_html = f"<h2>Diagnosis</h2><pre>{html.escape(format_result(diagnosis))}</pre>"
    body = "".join(f'<figure><img src="{n}" alt="{html.escape(c)}"><figcaption>{c}</figcaption></figure>'
                   for n, c in figs)
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>MR strut workbench report</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}} img{{max-width:100%}}
table{{border-collapse:collapse}} td,th{{border:1px solid #999;padding:3px 8px}}</style></head><body>
<h1>MR strut workbench report</h1>
<p>{len(runs)} tests, {sum(r.duration_s for r in runs):.1f} s of data. Models simulated in {t_sim:.1f} s.
NRMSE = ||y - yhat|| / ||y - mean(y)|| pooled over the campaign; fit % = 100 (1 - NRMSE).</p>
<h2>Error ladder</h2><table><tr><th>model</th><th>p_fluid</th><th>p_gas</th><th>force</th></tr>{rows}</table>
{diag_html}
<h2>Figures</h2>{body}
</body></html>
"""
    (tmp / "index.html").write_text(page)
    stage.commit()
    if not quiet:
        print(f"report: {len(figs)} figures in {time.perf_counter() - t0:.1f} s -> {out / 'index.html'}")
    return out


def main(args: argparse.Namespace) -> int:
    from ..cli import _effects_arg
    from .diagnose import load_runs
    from .loading import check_inputs

    runs = load_runs(args.paths, bool(getattr(args, "raw_displacement", False)))
    effects = _effects_arg(getattr(args, "effects", ""))
    start = load_parameter_set(args.params)
    check_inputs(runs, start)
    quiet = bool(getattr(args, "quiet", False))
    models: list[tuple[str, ParameterSet]] = []
    if getattr(args, "no_fit", False):
        models.append(("given parameters", start.with_effects(effects)))
    else:
        camp = S.Campaign.build(runs)
        prog = S.Progress(quiet=quiet)
        with S.Evaluator(camp) as ev:
            ps = start
            fit = S.lm_fit(ev, ps, S.BASE_FREE, max_nfev=30, progress=prog)
            models.append(("baseline (fitted)", fit.params))
            added: list[str] = []
            for e in effects:
                from ..effects import get_effect

                added.append(e)
                ps = fit.params.with_effects(added)
                eff = get_effect(e)
                if S._sentinel(e) or ps.values[eff.strength] == eff.neutral:
                    ps.values[eff.strength] = S.probe_value(e)
                free = list(S.BASE_FREE) + [p for a in added for p in get_effect(a).fitted]
                fit = S.lm_fit(ev, ps, free, max_nfev=30, progress=prog)
                models.append(("+ " + " + ".join(added), fit.params))
    write_report(runs, args.out, models=models, quiet=quiet)
    print(f"report: {Path(args.out) / 'index.html'}")
    return 0


__all__ = ["write_report", "main", "math"]
