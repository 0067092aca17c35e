"""What the final model still leaves unexplained, and where (``verdict.unexplained``).

The diagnosis' campaign vector is weighted by each channel's white-noise level (estimated from the
data, ``sensitivity.noise_sigma``), so a model that explains everything but the sensor noise leaves
a weighted residual of RMS 1 on every channel.  On a channel with n evaluated samples and a
measured spread D = ||y - mean(y)|| (weighted units) that is the noise floor of the pooled NRMSE,
``nrmse_floor = sqrt(n) / D``: the NRMSE no model can beat.

A channel is *unexplained* when its final residual RMS exceeds ``UNEXPLAINED_RATIO`` noise
standard deviations (the same factor the workbench asks of a baseline "at the noise").  For each
such channel:

* ``share_left``: of the residual power the baseline left above the noise floor, the share the
  final model still leaves, (||e_final||^2 - n) / (||e_base||^2 - n) clipped to [0, 1]; 1.0
  when nothing was added;
* ``where``: the excess power sum(e^2 - 1) over the samples of each test, each test kind and each
  regime cell (velocity band x current x direction x transient/steady, the classes of
  ``metrics.sample_classes``), as shares of the channel's excess, largest first.  A share is the
  fraction of what is left that lies there, so a few cells carrying most of it say where to look.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .metrics import sample_classes

UNEXPLAINED_RATIO = 1.5   # residual RMS above this many noise standard deviations is a misfit
WHERE_TOP = 3             # cells listed per group (tests, regimes); every kind above WHERE_MIN_SHARE
WHERE_MIN_SHARE = 0.05


def regime_labels(camp: Any) -> dict[str, np.ndarray]:
    """Per run, each evaluated sample's regime cell ("0.02-0.05 m/s, 1 A, compression, steady").
    A run's samples are decimated alike on every channel, so one array serves all of them."""
    out: dict[str, np.ndarray] = {}
    for r in camp.runs:
        stride = camp.stride[r.name]
        n = len(range(0, r.n, stride))
        cls = sample_classes(r)

        def lab(group: str, cls: dict = cls, stride: int = stride, n: int = n) -> np.ndarray:
            labels = np.full(n, "", dtype=object)
            for label, m in cls[group].items():
                labels[m[::stride][:n]] = label
            return labels

        out[r.name] = (lab("velocity_band_m_s") + " m/s, " + lab("current_a") + " A, " + lab("direction") + ", "
                       + lab("regime"))
    return out


def where(camp: Any, e: np.ndarray, channel: str, regimes: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Shares of the channel's excess residual power by test, kind and regime cell (see module);
    ``regimes``: :func:`regime_labels` of the campaign."""
    excess: dict[tuple[str, str], float] = {}

    def add(group: str, label: str, seg: np.ndarray) -> None:
        excess[(group, label)] = excess.get((group, label), 0.0) + float(np.sum(seg * seg - 1.0))

    for r in camp.runs:
        sl = camp.index.get((r.name, channel))
        if sl is None:
            continue
        seg = e[sl]
        add("test", r.name, seg)
        add("kind", str(r.kind or "unknown"), seg)
        cell = regimes[r.name]
        for label in np.unique(cell):
            add("regime", str(label), seg[cell == label])
    total = sum(v for (g, _), v in excess.items() if g == "test" and v > 0)
    if total <= 0:
        return []
    out: list[dict[str, Any]] = []
    for group in ("kind", "test", "regime"):
        items = sorted(((lab, v / total) for (g, lab), v in excess.items() if g == group and v > 0),
                       key=lambda kv: -kv[1])
        keep = [kv for kv in items if kv[1] >= WHERE_MIN_SHARE] if group == "kind" else items[:WHERE_TOP]
        out.extend({"group": group, "label": lab, "share": round(share, 4)} for lab, share in keep)
    return out


def _spread(camp: Any, y: np.ndarray, channel: str, valid: np.ndarray, runs: set[str] | None = None
            ) -> tuple[np.ndarray, int, float]:
    """(mask, n, D) of a channel's evaluated samples: D = ||y - mean(y)|| (0 with under 2 samples)."""
    m = camp.channel_mask(channel, runs) & valid
    n = int(m.sum())
    return m, n, (float(np.linalg.norm(y[m] - y[m].mean())) if n >= 2 else 0.0)


def _valid(camp: Any) -> np.ndarray:
    return camp.valid if camp.valid is not None else np.ones(camp.n, bool)


def noise_floors(camp: Any, y: np.ndarray) -> dict[str, float]:
    """Per channel, the campaign NRMSE of a model that explains all but the noise, sqrt(n) / D."""
    valid = _valid(camp)
    out: dict[str, float] = {}
    for c in camp.channels:
        _m, n, den = _spread(camp, y, c, valid)
        if den > 0:
            out[c] = math.sqrt(n) / den
    return out


def unexplained(camp: Any, y: np.ndarray, yhat_final: np.ndarray, yhat_baseline: np.ndarray,
                runs: set[str] | None = None) -> list[dict[str, Any]]:
    """``verdict.unexplained``: one entry per channel whose final residual is above its floor."""
    out: list[dict[str, Any]] = []
    valid = _valid(camp)
    regimes: dict[str, np.ndarray] | None = None  # computed once, when a channel needs them
    e = np.where(valid, y - yhat_final, 0.0)
    for c in camp.channels:
        m, n, den = _spread(camp, y, c, valid, runs)
        if den <= 0:
            continue
        ssr = float(np.sum(e[m] ** 2))
        ratio = math.sqrt(ssr / n)
        if ratio <= UNEXPLAINED_RATIO:
            continue
        ssr_base = float(np.sum((y[m] - yhat_baseline[m]) ** 2))
        base_excess = ssr_base - n
        share_left = 1.0 if base_excess <= 0 else float(min(1.0, max(0.0, (ssr - n) / base_excess)))
        if regimes is None:
            regimes = regime_labels(camp)
        out.append({"channel": c, "nrmse": math.sqrt(ssr) / den, "nrmse_floor": math.sqrt(n) / den,
                    "ratio_to_floor": ratio, "share_left": share_left,
                    "nrmse_baseline": math.sqrt(ssr_base) / den, "where": where(camp, e, c, regimes)})
    return out


def describe(items: Sequence[dict[str, Any]], named: Sequence[str]) -> list[str]:
    """Plain-words lines for the printout, the report and the demo."""
    lines = []
    for u in items:
        kinds = [w for w in u["where"] if w["group"] == "kind"][:2]
        tests = [w for w in u["where"] if w["group"] == "test"][:2]
        regimes = [w for w in u["where"] if w["group"] == "regime"][:2]

        def fmt(ws: list[dict[str, Any]]) -> str:
            return ", ".join(f"{w['label']} {100 * w['share']:.0f} %" for w in ws)

        who = "the baseline" if not named else "the model with " + " + ".join(named)
        lines.append(f"unexplained: {who} does not reach the noise on {u['channel']} (NRMSE {u['nrmse']:.4f} "
                     f"against a floor of {u['nrmse_floor']:.4f}, {u['ratio_to_floor']:.1f} x the noise; "
                     f"{100 * u['share_left']:.0f} % of the baseline's misfit left)")
        lines.append(f"  mostly in kinds: {fmt(kinds) or '-'}; tests: {fmt(tests) or '-'}; "
                     f"regimes: {fmt(regimes) or '-'}")
    return lines
