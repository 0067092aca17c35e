"""``mr-strut``: the workbench command line (DESIGN.md, "The workbench loop").

Subcommands: simulate, inspect, validate, diagnose, report, campaign, demo.  Bad input gives
one line on stderr naming the file and the problem, exit status 2, and no output file.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from .io_csv import DataError
from .params import ConfigError


class UsageError(ValueError):
    """Bad command-line input."""


def _effects_arg(text: str | None) -> list[str]:
    return [e.strip() for e in text.split(",") if e.strip()] if text else []


def _set_args(items: Sequence[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or ():
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise UsageError(f"--set {item!r}: value is not a number") from None
    return out


def _excitation(path: str):
    """(run, what its rows are called) of simulate's input: a CSV excitation, or the run a bag
    holds (as the workbench reads it, displacement as measured), driven by its x and current."""
    from .io_csv import read_excitation

    if Path(path).suffix.lower() == ".csv":
        return read_excitation(path), "row"
    from .workbench.loading import load_source

    runs = load_source(Path(path), denoise_displacement=False)
    return runs[0], "sample"


def cmd_simulate(a: argparse.Namespace) -> int:
    import numpy as np

    from .io_csv import write_columns
    from .params import load_parameter_set
    from .strut import StrutModel, outside_stroke, stroke_hint

    params = load_parameter_set(a.params, _effects_arg(a.effects), _set_args(a.set))
    to_bag = not a.out.lower().endswith(".csv")
    if to_bag:
        from .prediction_bag import refuse_existing

        refuse_existing(a.out)  # before the simulation, not after it
    run, row = _excitation(a.input)
    x = run.displacement_m
    i = outside_stroke(x, params)  # beyond it the prediction is NaN: refuse, do not write NaN
    if i is not None:
        raise DataError(f"{a.input}: {row} {i + 1}: displacement_m {x[i]:.6g} m is outside the stroke, "
                        f"0 .. {params['stroke_m']:g} m (stroke_m){stroke_hint(x, i)}")
    model = StrutModel(params, form=a.form, method=a.method)
    pred = model.simulate(run.time_s, run.displacement_m, run.velocity_m_s, run.current_a)
    finite = np.isfinite(pred.p_fluid_pa) & np.isfinite(pred.p_gas_pa) & np.isfinite(pred.force_n)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise DataError(f"{a.input}: the prediction is not finite from {row} {i + 1} (t = {run.time_s[i]:.6g} s) "
                        f"with params {a.params}: nothing written")
    columns = {
        "time_s": run.time_s, "displacement_m": run.displacement_m, "current_a": run.current_a,
        "velocity_m_s": run.velocity_m_s, "p_fluid_pa": pred.p_fluid_pa, "p_gas_pa": pred.p_gas_pa,
        "force_n": pred.force_n,
    }
    if to_bag:
        from .prediction_bag import write_prediction_bag

        write_prediction_bag(a.out, columns, float(run.meta.get("start_time_s", 0.0)), {
            "generator": "mr-strut simulate", "source": str(a.input), "params": str(a.params),
            "effects": list(params.effects), "form": a.form, "method": a.method,
            "parameters": {k: float(v) for k, v in params.values.items()}})
    else:
        write_columns(a.out, columns)
    print(f"wrote {a.out}: {run.n} samples, {run.duration_s:.3f} s, params {a.params}, "
          f"effects {','.join(params.effects) or 'none'}")
    return 0


def cmd_inspect(a: argparse.Namespace) -> int:
    from .inspect_data import format_inspection, inspect_path

    for p in a.paths:
        print(format_inspection(inspect_path(p)))
    return 0


def cmd_campaign(a: argparse.Namespace) -> int:
    """Write the paper's campaign as excitation CSV files (one per test)."""
    from .excitation import paper_campaign
    from .io_csv import write_columns

    out = Path(a.out)
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"{out}: exists and is not empty; refusing to overwrite")
    for run in paper_campaign():
        write_columns(out / f"{run.name}.csv", {"time_s": run.time_s, "displacement_m": run.displacement_m,
                                                "velocity_m_s": run.velocity_m_s, "current_a": run.current_a})
    print(f"wrote the paper campaign to {out}")
    return 0


def _workbench(name: str) -> Callable[[argparse.Namespace], int]:
    def run(a: argparse.Namespace) -> int:
        import importlib

        mod = importlib.import_module(f".workbench.{name}", __package__)
        return int(mod.main(a))

    return run


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mr-strut", description="MR strut model workbench")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="drive the model with an excitation CSV or a recorded bag")
    s.add_argument("input", help="CSV with time_s,displacement_m,current_a[,velocity_m_s], or a bag "
                                 "(its measured displacement and current drive the model)")
    s.add_argument("--out", required=True, help="output CSV (*.csv), or a new bag directory the workbench reads")
    s.add_argument("--params", default="identified", help="initial | identified | FILE.yaml")
    s.add_argument("--effects", default="", help="comma-separated effect names")
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (SI)")
    s.add_argument("--form", default="mass", choices=["mass", "constant_density"],
                   help="chamber continuity: mass-conserving (default) or the paper's constant-density form")
    s.add_argument("--method", default="rk4", choices=["rk4", "ab2"],
                   help="integrator at the <= 25 us step: RK4 (default) or two-step Adams-Bashforth "
                        "(one evaluation per step: ~3x faster, agrees with RK4 to ~1e-4 NRMSE)")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("inspect", help="what a bag, CSV or directory holds")
    s.add_argument("paths", nargs="+")
    s.set_defaults(func=cmd_inspect)

    s = sub.add_parser("campaign", help="write the paper's campaign excitations as CSV")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_campaign)

    for name, helptext in (("validate", "fit the model and show where it fails"),
                           ("diagnose", "rank the missing effects by evidence"),
                           ("report", "HTML report with the paper's figures")):
        s = sub.add_parser(name, help=helptext)
        s.add_argument("paths", nargs="+", help="bags, CSV files or directories of runs")
        s.add_argument("--params", default="identified", help="starting parameters: initial | identified | FILE")
        s.add_argument("--effects", default="", help="effects to include (comma-separated)")
        s.add_argument("--json", default=None, help="write machine-readable results here")
        s.add_argument("--no-fit", action="store_true", help="compare with the given parameters, no fitting")
        s.add_argument("--quiet", action="store_true", help="no progress bars")
        s.add_argument("--raw-displacement", action="store_true",
                       help="drive the model with the displacement as measured (as the live observer does), "
                            "not denoised")
        if name == "report":
            s.add_argument("--out", required=True, help="output directory for index.html and figures")
        s.set_defaults(func=_workbench(name))

    s = sub.add_parser("demo", help="the main job: campaign on the sim twin with a hidden effect, then the loop")
    s.add_argument("--hidden", default="minor_loss", help="effect hidden in the twin's truth")
    s.add_argument("--out", default="out/demo", help="working directory")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_workbench("demo"))
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return int(a.func(a))
    except (ConfigError, DataError, UsageError) as exc:
        print(f"mr-strut {a.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # bag errors and frame errors from optional modules
        if type(exc).__name__ in ("BagError", "FrameError", "WorkbenchError"):
            print(f"mr-strut {a.command}: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
