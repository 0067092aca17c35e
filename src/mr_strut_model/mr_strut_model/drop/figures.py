"""The drop sweep's figures (matplotlib, Agg): force-stroke loops, force and current against
time, efficiency against sink speed, and what the yield-stress lag costs (docs/drop.md).

The labels are the sweep's strategy labels (``passive 1.5 A``, ``ideal absorber``, ...); what
was run is the sweep's business (mr_strut_controller.drop_sweep), this module only draws it.
"""

from __future__ import annotations

from pathlib import Path

from .simulate import DropRun

ABSORBER = "absorber, lag 1.8 ms, compensated"
IDEAL = "ideal absorber"


def _index(points: list[dict], at: tuple[float, float]) -> int:
    return next(i for i, p in enumerate(points) if (p["upper_mass_kg"], p["sink_speed_m_s"]) == at)


def _passive(c: float) -> str:
    return f"passive {c:g} A"


def write_figures(out: Path, points: list[dict], runs: dict[tuple[int, str], DropRun], summary: dict,
                  design: tuple[float, float], low: tuple[float, float]) -> list[Path]:
    """Write the four PNG figures into ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i_design = _index(points, design)
    i_low = _index(points, low)
    c_design = summary["design_point"]["best_passive_current_a"]
    best = {i: r["best_passive_current_a"] for i, r in enumerate(summary["points"])}
    written = []

    # force-stroke loops at the design point and at the lightest drop
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, i in zip(axes, (i_design, i_low), strict=True):
        p = points[i]
        labels = [ABSORBER, IDEAL, _passive(c_design)] + ([_passive(best[i])] if best[i] != c_design else [])
        for lab in labels:
            run = runs.get((i, lab))
            if run is None:
                continue
            eff = p["results"][lab]["efficiency"]
            ax.plot(run.stroke_m * 1e3, run.total_force_n / 1e3, label=f"{lab} (eta {eff:.2f})")
        ax.axvline(run.stroke_limit_m * 1e3, color="k", lw=0.8, ls=":")
        ax.set_title(f"m1 {p['upper_mass_kg']:g} kg at {p['sink_speed_m_s']:g} m/s ({p['impact_energy_j']:.0f} J)")
        ax.set_xlabel("stroke [mm]")
        ax.set_ylabel("strut force [kN]")
        ax.legend(fontsize=7, loc="lower center")  # a fixed place: "best" searches every point
    fig.tight_layout()
    written.append(out / "force_stroke.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    # force and current against time at the design point
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for lab in (ABSORBER, IDEAL, _passive(c_design)):
        run = runs.get((i_design, lab))
        if run is None:
            continue
        a1.plot(run.time_s * 1e3, run.total_force_n / 1e3, label=lab)
        a2.plot(run.time_s * 1e3, run.current_a, label=lab)
    a1.set_ylabel("strut force [kN]")
    a2.set_ylabel("coil current [A]")
    a2.set_xlabel("time from touch-down [ms]")
    a1.set_title(f"design point: m1 {design[0]:g} kg at {design[1]:g} m/s")
    a1.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    written.append(out / "force_current_time.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    # efficiency against sink speed, one panel per mass
    def by_mass(lab_of, key: str = "efficiency") -> dict[float, tuple[list[float], list[float]]]:
        out_: dict[float, tuple[list[float], list[float]]] = {}
        for i, p in enumerate(points):
            r = p["results"][lab_of(i)]
            xs, ys = out_.setdefault(p["upper_mass_kg"], ([], []))
            xs.append(p["sink_speed_m_s"])
            ys.append(float("nan") if r["bottomed"] else r[key])
        return out_

    masses = sorted({p["upper_mass_kg"] for p in points})
    for name, series in (
        ("efficiency_sink_speed.png", [(ABSORBER, lambda i: ABSORBER), (IDEAL, lambda i: IDEAL),
                                       (f"passive {c_design:g} A (design point's)", lambda i: _passive(c_design)),
                                       ("best passive at each point", lambda i: _passive(best[i]))]),
        ("lag_cost.png", [(lab, (lambda i, lab=lab: lab)) for lab in summary["lag"]]),
    ):
        fig, axes = plt.subplots(1, len(masses), figsize=(5.5 * len(masses), 4.2), squeeze=False)
        for ax, m in zip(axes[0], masses, strict=True):
            for lab, lab_of in series:
                xs, ys = by_mass(lab_of)[m]
                ax.plot(xs, ys, marker="o", label=lab)
            ax.axhline(summary["efficiency_goal"], color="k", lw=0.8, ls=":")
            ax.set_title(f"m1 {m:g} kg (a gap: the strut bottoms)")
            ax.set_xlabel("sink speed [m/s]")
            ax.set_ylabel("efficiency (work / peak force x stroke)")
            ax.legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        written.append(out / name)
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written
