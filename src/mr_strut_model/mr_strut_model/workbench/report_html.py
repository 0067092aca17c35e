"""The report's interactive pages: measured vs model over time with the residual beneath.

One page per test (``tests/<test>.html``), every measured channel stacked under the test's inputs
(displacement and coil current): for each channel the measured signal (black) and each model of
the ladder (one colour per rung) over time, and beneath it the residual measured - model, in the
style of MATLAB's ``compare``.  The pages are plotly figures a reader can zoom and pan; they load
the plotly library from one copy in the report directory (``plotly.min.js``), so the report opens
offline, from a file browser or a copied folder, with no network.

Traces are thinned for size to at most :data:`MAX_POINTS` points with the extrema of every
bucket of samples kept (a noisy signal keeps its envelope, a spike its peak).  Samples where a
transducer sat at the end of its range are drawn as measured but carry no residual: the fits and
statistics leave them out too.

The index page's error map (which tests and regimes carry the error, and how each rung of the
ladder changes it) is computed here on the samples the campaign NRMSE is computed on, so the
shares of a channel's squared error add up to the ladder's number for that channel.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..dataset import TestRun

MAX_POINTS = 2000
MEASURED_COLOUR = "#000000"
MEASURED_WIDTH = 2.5  # px: the measured line beneath the models' 1.5 px lines stays visible where they agree
# one colour per rung of the ladder (matplotlib's tab10, as the PNG figures)
RUNG_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")
INPUT_COLOURS = ("#7f7f7f", "#bcbd22")
CHANNEL_UNITS = {"p_fluid": ("p_fluid [MPa]", 1e6, "residual [kPa]", 1e3),
                 "p_gas": ("p_gas [MPa]", 1e6, "residual [kPa]", 1e3),
                 "force": ("force [kN]", 1e3, "residual [N]", 1.0)}
PLOTLY_JS = "plotly.min.js"
SPEED_BANDS_M_S = (0.005, 0.05, 0.15, 0.3)  # band edges of |velocity| for the regime table


def thin_indices(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of at most ``max_points`` samples of ``y``: each bucket's min and max (in time
    order) and the first and last sample; NaN samples are passed over where a bucket has others."""
    y = np.asarray(y, float)
    n = y.size
    if n <= max_points:
        return np.arange(n)
    n_buckets = max(1, (max_points - 2) // 2)
    size = -(-n // n_buckets)
    pad = np.full(n_buckets * size, np.nan)
    pad[:n] = y
    blocks = pad.reshape(n_buckets, size)
    nan = np.isnan(blocks)
    lo = np.argmin(np.where(nan, np.inf, blocks), axis=1)
    hi = np.argmax(np.where(nan, -np.inf, blocks), axis=1)
    base = np.arange(n_buckets) * size
    keep = np.concatenate([[0, n - 1], base + lo, base + hi])
    return np.unique(np.clip(keep, 0, n - 1))


def typed_array(values: np.ndarray) -> dict:
    """A plotly.js typed array (float32, base64): a quarter of the size of the numbers as text."""
    a = np.ascontiguousarray(np.asarray(values, dtype="<f4"))
    return {"dtype": "f4", "bdata": base64.b64encode(a.tobytes()).decode("ascii")}


def decode_typed_array(spec: object) -> np.ndarray:
    """The numbers of a trace's x or y (a typed array or a plain list)."""
    if isinstance(spec, dict) and "bdata" in spec:
        return np.frombuffer(base64.b64decode(spec["bdata"]), dtype=np.dtype(spec.get("dtype", "f8"))).astype(float)
    return np.asarray(spec if spec is not None else [], dtype=float)


def _trace(t: np.ndarray, y: np.ndarray, name: str, colour: str, axis: int, width: float = 1.5,
           group: str | None = None, legend: bool = True, max_points: int = MAX_POINTS,
           secondary: bool = False) -> dict:
    idx = thin_indices(y, max_points)
    return {"type": "scatter", "mode": "lines", "name": name, "x": typed_array(t[idx]), "y": typed_array(y[idx]),
            "line": {"color": colour, "width": width}, "legendgroup": group or name, "showlegend": legend,
            "xaxis": "x", "yaxis": f"y{axis + 100 if secondary else axis}" if (axis > 1 or secondary) else "y",
            "connectgaps": False}


@dataclass
class Rung:
    """One model of the ladder as the pages draw it: its label and predictions per test."""

    label: str
    preds: Mapping[str, object]
    nrmse: Mapping[str, float | None]


def _fit_text(v: float | None) -> str:
    return f"{100.0 * (1.0 - v):.1f} %" if v is not None and math.isfinite(v) else "-"


def compare_figure(run: TestRun, measured: TestRun, rungs: Sequence[Rung], channels: Sequence[str],
                     per_test: Mapping[str, Mapping[str, Mapping[str, float | None]]],
                     max_points: int = MAX_POINTS) -> dict:
    """The plotly figure (a JSON-ready dict) of one test: its inputs, then per channel the
    measured signal and every rung's model, and beneath it the residual (``metrics.residual``:
    censored where the transducer clipped).  ``run`` is the test as the models were driven,
    ``measured`` as recorded.  Rows share the time axis: zooming one zooms all."""
    from .metrics import residual

    heights = [0.6] + [1.0, 0.6] * len(channels)
    gap = 0.05
    total = sum(heights) + gap * (len(heights) - 1)
    domains, top = [], 1.0
    for h in heights:
        domains.append((max(0.0, top - h / total), top))
        top -= (h + gap) / total
    t = np.asarray(measured.time_s - measured.time_s[0], float)
    data = [_trace(t, measured.displacement_m * 1e3, "displacement_m [mm]", INPUT_COLOURS[0], 1, 1.2, "inputs",
                   max_points=max_points),
            _trace(t, measured.current_a, "current_a [A]", INPUT_COLOURS[1], 1, 1.2, "inputs", max_points=max_points,
                   secondary=True)]
    layout: dict = {
        "height": 250 + 260 * len(channels), "hovermode": "x unified",
        "font": {"color": "#444444", "size": 12}, "paper_bgcolor": "#ffffff", "plot_bgcolor": "#ffffff",
        "margin": {"l": 70, "r": 60, "t": 40, "b": 45},
        "legend": {"orientation": "h", "x": 0.0, "y": 1.0, "yanchor": "bottom"},
        "xaxis": {"anchor": f"y{len(heights)}", "title": {"text": "time from the test's start [s]"},
                  "showgrid": True, "gridcolor": "#eeeeee", "zeroline": False, "linecolor": "#888888"},
        "annotations": [],
    }

    def axis(k: int, title: str, **extra: object) -> None:
        key = "yaxis" if k == 1 else f"yaxis{k}"
        lo, hi = domains[k - 1]
        layout[key] = {"domain": [lo, hi], "anchor": "x", "title": {"text": title}, "showgrid": True,
                       "gridcolor": "#eeeeee", "zeroline": False, "linecolor": "#888888", **extra}

    def caption(k: int, text: str) -> None:
        layout["annotations"].append({"text": text, "xref": "paper", "yref": "paper", "x": 0.5,
                                      "y": domains[k - 1][1], "yanchor": "bottom", "showarrow": False,
                                      "font": {"size": 11}})

    axis(1, "x [mm]")
    layout["yaxis101"] = {"overlaying": "y", "side": "right", "anchor": "x", "title": {"text": "i [A]"},
                          "showgrid": False, "zeroline": False}
    caption(1, "inputs: displacement [mm] (grey), coil current [A] (olive, right axis)")
    for k, c in enumerate(channels):
        label, scale, rlabel, rscale = CHANNEL_UNITS[c]
        row = 2 + 2 * k
        y = np.asarray(measured.channel(c), float)
        data.append(_trace(t, y / scale, "measured", MEASURED_COLOUR, row, MEASURED_WIDTH, "measured", legend=k == 0,
                           max_points=max_points))
        for j, rung in enumerate(rungs):
            colour = RUNG_COLOURS[j % len(RUNG_COLOURS)]
            yh = np.asarray(rung.preds[run.name].channel(c), float)
            data.append(_trace(t, yh / scale, rung.label, colour, row, 1.5, rung.label, legend=k == 0,
                               max_points=max_points))
            data.append(_trace(t, residual(y, yh) / rscale, f"residual, {rung.label}", colour, row + 1, 1.2,
                               rung.label, legend=False, max_points=max_points))
        fits = ", ".join(f"{r.label}: {_fit_text(per_test.get(r.label, {}).get(c, {}).get('nrmse'))}" for r in rungs)
        axis(row, label)
        axis(row + 1, rlabel, zeroline=True, zerolinecolor="#999999")
        caption(row, f"{c}: measured (black) vs model; fit about the test's mean: {fits}")
        caption(row + 1, f"{c}: residual, measured - model")
    return {"data": data, "layout": layout}


def write_plotly_library(out: Path) -> None:
    """One copy of the plotly library the pages load (the report must open with no network)."""
    from plotly.offline import get_plotlyjs

    (out / PLOTLY_JS).write_text(get_plotlyjs(), encoding="utf-8")


def write_compare_page(path: Path, fig: dict, title: str, nav: str, notes: Sequence[str] = ()) -> None:
    """The page of one test and channel: links, notes, the figure (plotly from ../plotly.min.js)."""
    note_html = "".join(f"<p class='note'>{html.escape(n)}</p>" for n in notes)
    spec = json.dumps(fig, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<script src="../{PLOTLY_JS}"></script>
<style>body{{font-family:sans-serif;margin:8px 16px;color:#333333}} .nav a{{margin-right:1em}}
.note{{color:#555555}}</style>
</head><body>
<div class="nav">{nav}</div>
<h2>{html.escape(title)}</h2>{note_html}
<div id="compare"></div>
<script>
const fig = {spec};
if (typeof Plotly === "undefined") {{
  console.error("{PLOTLY_JS} did not load: it belongs in the report directory beside index.html");
}} else {{
  Plotly.newPlot("compare", fig.data, fig.layout, {{displaylogo: false, responsive: true}})
    .then(() => document.body.setAttribute("data-traces-drawn", String(fig.data.length)));
}}
</script>
</body></html>
"""
    path.write_text(page, encoding="utf-8")


# --- the error map: which tests and regimes carry the error -------------------------------------
def error_map(camp, stacks: Sequence[np.ndarray]) -> dict:
    """Per test and channel, each rung's squared error as a share of the first rung's (the
    baseline's) campaign squared error in that channel, its RMS residual [SI] and its NRMSE about
    the test's own mean, on the campaign's evaluation samples (the samples of the ladder's NRMSE).
    ``stacks`` are the rungs' weighted outputs stacked like ``camp.y``.  The baseline's shares add
    up to 1 and a later rung's to (its NRMSE / the baseline's)^2, so a cell shows how much error a
    test carries and how each added effect changes it.  Also the same by test kind and by speed
    band (compression / extension)."""
    y = camp.y
    valid = camp.valid if camp.valid is not None else np.ones(y.size, bool)
    out: dict = {"tests": {}, "kinds": {}, "bands": {}}
    totals: dict[tuple[int, str], float] = {}
    for j, yh in enumerate(stacks):
        for c in camp.channels:
            m = camp.channel_mask(c) & valid
            totals[(j, c)] = float(np.sum((y[m] - yh[m]) ** 2))
    band_names = _band_names()
    for r in camp.runs:
        kind = r.kind or str(r.meta.get("test_kind", "")) or "unknown"
        rec: dict = {}
        for c in camp.channels:
            s = camp.index[(r.name, c)]
            ok = valid[s]
            sig = camp.sigma[c]
            ys = y[s][ok]
            v = r.velocity_m_s[::camp.stride[r.name]][: s.stop - s.start][ok]
            bands = _band_of(v)
            cells = []
            for j, yh in enumerate(stacks):
                e = ys - yh[s][ok]
                sse = float(np.sum(e ** 2))
                tot = totals[(0, c)]
                den = float(np.linalg.norm(ys - ys.mean())) if ys.size else 0.0
                cells.append({"share": sse / tot if tot > 0 else 0.0,
                              "rms": float(math.sqrt(sse / ys.size)) * sig if ys.size else None,
                              "nrmse": float(math.sqrt(sse) / den) if den > 0 else None})
                kd = out["kinds"].setdefault(kind, {}).setdefault(c, [0.0] * len(stacks))
                kd[j] += sse / tot if tot > 0 else 0.0
                for b, name in enumerate(band_names):
                    bd = out["bands"].setdefault(name, {}).setdefault(c, [0.0] * len(stacks))
                    bd[j] += float(np.sum(e[bands == b] ** 2)) / tot if tot > 0 else 0.0
            rec[c] = cells
        out["tests"][r.name] = {"kind": kind, "channels": rec}
    return out


def _band_names() -> list[str]:
    edges = SPEED_BANDS_M_S
    names = [f"at rest (|v| < {edges[0]:g} m/s)"]
    for sign in ("compression", "extension"):
        for a, b in zip(edges, list(edges[1:]) + [math.inf]):
            names.append(f"{sign} {a:g}-{b:g} m/s" if math.isfinite(b) else f"{sign} > {a:g} m/s")
    return names


def _band_of(v: np.ndarray) -> np.ndarray:
    edges = np.asarray(SPEED_BANDS_M_S)
    speed = np.abs(v)
    k = np.searchsorted(edges, speed, side="right") - 1  # -1 below the first edge: at rest
    n_sign = len(edges)
    out = np.where(k < 0, 0, 1 + np.clip(k, 0, n_sign - 1) + np.where(v < 0, n_sign, 0))
    return out.astype(int)


def _cell_style(share: float) -> str:
    """Background shading by share of the channel's error: white (0) to red (>= 50 %)."""
    a = min(1.0, max(0.0, share / 0.5))
    g = int(round(255 - 155 * a))
    return f"background:rgb(255,{g},{g})"


def error_map_html(emap: dict, labels: Sequence[str], channels: Sequence[str],
                   page_of: Mapping[str, Mapping[str, str]]) -> tuple[str, str, str]:
    """Tables of the error map: tests (rows) x channel and rung (columns), then by kind and speed band."""
    head1 = "".join(f"<th colspan='{len(labels)}'>{html.escape(c)}</th>" for c in channels)
    head2 = "".join(f"<th>{html.escape(lab)}</th>" for _ in channels for lab in labels)
    rows = []
    for name, rec in emap["tests"].items():
        cells = []
        for c in channels:
            for j, _lab in enumerate(labels):
                cell = rec["channels"][c][j]
                tip = f"RMS residual {cell['rms']:.4g} (SI)" if cell["rms"] is not None else ""
                if cell["nrmse"] is not None:
                    tip += f"; fit {100 * (1 - cell['nrmse']):.1f} % about the test's mean"
                link = page_of[name][c]
                cells.append(f"<td style='{_cell_style(cell['share'])}' title='{html.escape(tip)}'>"
                             f"<a href='{link}'>{100 * cell['share']:.1f}</a></td>")
        rows.append(f"<tr><td><a href='{page_of[name][channels[0]]}'>{html.escape(name)}</a></td>"
                    f"<td>{html.escape(rec['kind'])}</td>{''.join(cells)}</tr>")
    tests = (f"<table class='emap'><tr><th rowspan='2'>test</th><th rowspan='2'>kind</th>{head1}</tr>"
             f"<tr>{head2}</tr>{''.join(rows)}</table>")

    def grouped(title: str, groups: dict) -> str:
        body = []
        for g, per_c in groups.items():
            cells = "".join(f"<td style='{_cell_style(per_c[c][j])}'>{100 * per_c[c][j]:.1f}</td>"
                            for c in channels for j in range(len(labels)))
            body.append(f"<tr><td>{html.escape(g)}</td>{cells}</tr>")
        return (f"<table class='emap'><tr><th rowspan='2'>{html.escape(title)}</th>{head1}</tr>"
                f"<tr>{head2}</tr>{''.join(body)}</table>")

    return tests, grouped("test kind", emap["kinds"]), grouped("speed band", emap["bands"])


def page_name(test: str, channel: str) -> str:
    """Relative path of a test's page for one channel."""
    safe = "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in test)
    return f"tests/{safe}__{channel}.html"


def figure_traces(fig: dict) -> list[dict]:
    """Name, number of points and of finite points of every trace of a page's figure (the checks
    that no panel is empty read these)."""
    out = []
    for tr in fig["data"]:
        y = decode_typed_array(tr.get("y"))
        out.append({"name": tr.get("name"), "yaxis": tr.get("yaxis"), "points": int(y.size),
                    "finite": int(np.count_nonzero(np.isfinite(y)))})
    return out


def dump_json(obj: object) -> str:
    return json.dumps(obj, indent=1, allow_nan=False, default=float)
