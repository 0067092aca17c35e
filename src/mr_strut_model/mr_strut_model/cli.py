"""``mr-strut``: the workbench command line (docs/workbench.md).

Subcommands: simulate, inspect, validate, diagnose, report, campaign, demo, drop.

One error path (:func:`guarded`): bad input, an unreadable file (every ``OSError``), a file that
is not text, a parameter file out of bounds or an output that may not be written gives one line
on stderr, ``mr-strut CMD: error: PATH: FAULT``, exit status 2, and no output.  SIGINT (Ctrl-C)
and SIGTERM end the command with one line and exit status 128 + the signal's number (130, 143),
the temporaries removed.  Outputs follow :mod:`.outputs`: created new beside the target and
renamed into place when complete, never over an input of the run, an existing file or a
non-empty directory; ``--force`` replaces only the command's own earlier output.
"""

# ruff: noqa: E402  (the signal handlers go in before the other imports)
from __future__ import annotations

import os
import sys

from . import interrupts  # the standard library's os, signal and threading only

if __name__ == "__main__" or os.path.basename(sys.argv[0]) == "mr-strut":
    # run as the command: Ctrl-C while the modules load ends in one line (main() takes over)
    interrupts.exit_on_signals("mr-strut")

import argparse
import contextlib
import signal
from collections.abc import Callable, Sequence
from pathlib import Path

# only light imports here: SIGINT and SIGTERM are taken over before numpy, numba and the model load
from . import outputs

#: the columns ``simulate`` writes, in this order
SIMULATE_COLUMNS = ("time_s", "displacement_m", "current_a", "velocity_m_s", "p_fluid_pa", "p_gas_pa", "force_n")
SIMULATE_GENERATOR = "mr-strut simulate"
DEMO_DEFAULT_OUT = "out/demo"


class UsageError(ValueError):
    """Bad command-line input."""


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {n}")
    return n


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
    from .io_csv import DataError, read_excitation

    p = Path(path)
    os.stat(p)  # a missing path, a symlink loop, no permission: the OSError says which
    suffix = p.suffix.lower()
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        if suffix == ".csv":
            raise DataError(f"{path}: is a directory, not a CSV file")
        found = sorted(c.name for c in p.iterdir() if c.suffix.lower() in (".mcap", ".db3"))
        if found:
            raise DataError(f"{path}: has no metadata.yaml, so it is not a rosbag2 bag directory; it holds "
                            f"{found[0]}{' and more' if len(found) > 1 else ''}: pass that file to read it alone")
        raise DataError(f"{path}: a directory without metadata.yaml (not a rosbag2 bag); simulate takes one run: "
                        "a CSV file or a bag")
    if suffix == ".csv":
        return read_excitation(path), "row"
    from .workbench.loading import load_source

    runs = load_source(p, denoise_displacement=False)
    return runs[0], "sample"


def _params_input(spec: str | None) -> list[str]:
    """The parameter file among a command's inputs (not the packaged sets)."""
    return [spec] if spec and spec not in ("initial", "identified") and Path(spec).exists() else []


def cmd_simulate(a: argparse.Namespace) -> int:
    import numpy as np

    from .effects import names_of
    from .io_csv import DataError, write_columns
    from .params import load_parameter_set
    from .strut import StrutModel, outside_stroke, stroke_hint

    params = load_parameter_set(a.params, names_of(a.effects), _set_args(a.set))
    to_bag = not a.out.lower().endswith(".csv")
    inputs = [a.input, *_params_input(a.params)]
    # refused now, before the simulation, not after it
    if to_bag:
        outputs.plan(a.out, "dir", inputs=inputs, force=a.force,
                     owner=outputs.owned_bag(SIMULATE_GENERATOR, manifest="simulate"), command="simulate")
    else:
        outputs.plan(a.out, "file", inputs=inputs, force=a.force, owner=outputs.owned_file("simulate"),
                     command="simulate")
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
    columns = dict(zip(SIMULATE_COLUMNS, (run.time_s, run.displacement_m, run.current_a, run.velocity_m_s,
                                          pred.p_fluid_pa, pred.p_gas_pa, pred.force_n), strict=True))
    if to_bag:
        from .prediction_bag import write_prediction_bag

        write_prediction_bag(a.out, columns, float(run.meta.get("start_time_s", 0.0)), {
            "generator": SIMULATE_GENERATOR, "source": str(a.input), "params": str(a.params),
            "effects": list(params.effects), "form": a.form, "method": a.method,
            "parameters": {k: float(v) for k, v in params.values.items()}})
    else:
        write_columns(a.out, columns)
    print(f"wrote {a.out}: {run.n} samples, {run.duration_s:.3f} s, params {a.params}, "
          f"effects {','.join(params.effects) or 'none'}")
    from .workbench.loading import absolute_pressure_notes

    for note in absolute_pressure_notes([run], params):  # the input's own pressures, when it has them
        print(f"note: {a.input}: {note}")
    return 0


def cmd_inspect(a: argparse.Namespace) -> int:
    from .inspect_data import format_inspection, inspect_path

    for p in a.paths:
        if not os.path.exists(p):
            os.stat(p)  # a symlink loop or no permission: the OSError says which (a missing path too)
        print(format_inspection(inspect_path(p)))
    return 0


def cmd_campaign(a: argparse.Namespace) -> int:
    """Write the paper's campaign as excitation CSV files (one per test), as one new directory."""
    from .excitation import paper_campaign
    from .io_csv import columns_text

    outputs.plan(a.out, "dir", force=a.force, owner=outputs.owned_by_marker("mr-strut campaign"),
                 command="campaign")
    stage = outputs.stage_directory(a.out, marker="mr-strut campaign")
    for run in paper_campaign():
        (stage.path / f"{run.name}.csv").write_text(columns_text(
            {"time_s": run.time_s, "displacement_m": run.displacement_m, "velocity_m_s": run.velocity_m_s,
             "current_a": run.current_a}), encoding="utf-8")
    stage.commit()
    print(f"wrote the paper campaign to {a.out}")
    return 0


def cmd_demo(a: argparse.Namespace) -> int:
    """The main job, its working directory under the output discipline: the default one is the
    demo's own and is replaced when it holds nothing but the demo's earlier output; another
    ``--out`` is replaced only with ``--force``, on the same terms."""
    import shutil

    from .workbench import demo

    out = a.out if a.out is not None else DEMO_DEFAULT_OUT
    # the demo's own earlier working directory, unchanged since (its manifest): nothing else
    outputs.plan(out, "dir", force=a.force or a.out is None, owner=outputs.owned_by_marker("demo"), command="demo")
    work = Path(out).with_name(Path(out).name + ".tmp")  # where the demo builds it
    if work.exists():
        raise outputs.OutputError(f"{work}: exists (another demo running, or one interrupted?); remove it first")
    made = [d for d in [work.parent, *work.parent.parents] if not d.exists()]  # the demo makes these
    a.out = out
    try:
        return int(demo.main(a))
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        for d in made:  # deepest first: nothing left of a failed demo, not an empty out/
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


def cmd_drop(a: argparse.Namespace) -> int:
    """The landing-impact sweep: its laws live in mr_strut_controller (which depends on this
    package), found through the entry-point group ``mr_strut_model.drop_sweeps``."""
    from importlib.metadata import entry_points

    eps = sorted(entry_points(group="mr_strut_model.drop_sweeps"), key=lambda e: e.name)
    if not eps:
        raise UsageError("the drop sweep needs mr_strut_controller installed (it holds the current laws)")
    a.param_inputs = _params_input(a.params)
    return int(eps[0].load()(a))


def _workbench(name: str) -> Callable[[argparse.Namespace], int]:
    def run(a: argparse.Namespace) -> int:
        import importlib

        _plan_outputs(a)
        mod = importlib.import_module(f".workbench.{name}", __package__)
        return int(mod.main(a))

    return run


FORCE_HELP = "replace this command's own earlier output (nothing else is ever replaced)"


def _plan_outputs(a: argparse.Namespace) -> None:
    """The outputs of validate, diagnose and report, checked before any loading or fitting."""
    inputs = [*a.paths, *_params_input(getattr(a, "params", None))]
    if getattr(a, "json", None):
        outputs.plan(a.json, "file", inputs=inputs, force=a.force, deferred=True, command=a.command,
                     owner=outputs.owned_file(a.command))
    if a.command == "report":
        outputs.plan(a.out, "dir", inputs=inputs, force=a.force, owner=outputs.owned_by_marker("report"),
                     command="report")


def _effects_from_arg(s: argparse.ArgumentParser) -> None:
    s.add_argument("--effects-from", action="append", default=[], metavar="PATH",
                   help="load effect plug-ins from a .py file or a folder of them (repeatable; "
                        "docs/effects.md); they join the effects by name like the shipped ones")


def _check_input_kinds(a: argparse.Namespace) -> None:
    """The inputs named on the command line are regular files or directories: a device (or a
    link to /dev/zero) would be read for ever, a FIFO waited on."""
    named = [*(getattr(a, "paths", None) or []), getattr(a, "input", None), *_params_input(getattr(a, "params", None)),
             *(getattr(a, "effects_from", None) or []), *(getattr(a, "hide_from", None) or [])]
    for p in named:
        odd = outputs.not_regular(p) if p else None
        if odd is not None:
            raise UsageError(f"{p}: is {odd}; an input is a regular file or a directory")


def _run(a: argparse.Namespace) -> int:
    """The command, after its plug-ins are loaded and checked (a broken one is one line and exit 2)."""
    _check_input_kinds(a)
    if a.command in ("simulate", "validate", "diagnose", "report", "demo", "drop"):
        from .plugins import check_installed
        from .workbench.threads import one_blas_thread

        one_blas_thread()  # the same numbers here as on a Dask worker (workbench/cluster.py)
        check_installed()
    if getattr(a, "effects_from", None):
        from .plugins import load_from

        load_from(a.effects_from)
    return int(a.func(a))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mr-strut", description="MR strut model workbench")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="drive the model with an excitation CSV or a recorded bag")
    s.add_argument("input", help="CSV with time_s,displacement_m,current_a[,velocity_m_s], or a bag "
                                 "(its measured displacement and current drive the model)")
    s.add_argument("--out", required=True, help="output CSV (*.csv), or a new bag directory the workbench reads")
    s.add_argument("--force", action="store_true", help=FORCE_HELP)
    s.add_argument("--params", default="identified", help="initial | identified | FILE.yaml")
    s.add_argument("--effects", default="", help="comma-separated effect names")
    _effects_from_arg(s)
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
    s.add_argument("--out", required=True, help="a new directory for the CSV files")
    s.add_argument("--force", action="store_true", help=FORCE_HELP)
    s.set_defaults(func=cmd_campaign)

    for name, helptext in (("validate", "fit the model and show where it fails"),
                           ("diagnose", "rank the missing effects by evidence"),
                           ("report", "HTML report with the paper's figures")):
        s = sub.add_parser(name, help=helptext)
        s.add_argument("paths", nargs="+", help="bags, CSV files or directories of runs")
        s.add_argument("--params", default="identified", help="starting parameters: initial | identified | FILE")
        s.add_argument("--effects", default="", help="effects to include (comma-separated)")
        _effects_from_arg(s)
        if name != "report":
            s.add_argument("--json", default=None, help="write machine-readable results here (a new file)")
        if name == "diagnose":
            s.add_argument("--candidates", default="",
                           help="effects to consider (comma-separated; default: every effect not in --effects)")
        if name == "validate":
            s.add_argument("--fleet", action="store_true",
                           help="each PATH is its own campaign (a fleet of struts): one result per campaign "
                                "and a summary table")
            s.add_argument("--jobs", type=_positive_int, default=None,
                           help="--fleet: local worker processes (default: one per core)")
        if name != "report":
            s.add_argument("--scheduler", default=None, metavar="ADDRESS",
                           help="run the independent jobs (validate --fleet's campaigns, diagnose's candidate "
                                "refits) on the Dask scheduler at ADDRESS (default: $DASK_SCHEDULER_ADDRESS; "
                                "else on this machine)")
        s.add_argument("--no-fit", action="store_true", help="compare with the given parameters, no fitting")
        s.add_argument("--quiet", action="store_true", help="no progress bars")
        s.add_argument("--raw-displacement", action="store_true",
                       help="drive the model with the displacement as measured (as the live observer does), "
                            "not denoised")
        if name == "report":
            s.add_argument("--out", required=True, help="a new directory for index.html and figures")
        s.add_argument("--force", action="store_true", help=FORCE_HELP)
        s.set_defaults(func=_workbench(name))

    s = sub.add_parser("drop", help="landing-impact sweep: passive currents against the semi-active absorber")
    s.add_argument("--out", required=True, help="a new directory for drop.json, table.txt and the figures")
    s.add_argument("--force", action="store_true", help=FORCE_HELP)
    s.add_argument("--params", default="identified", help="the strut's parameters: initial | identified | FILE")
    s.add_argument("--effects", default="", help="effects in the strut's model (comma-separated)")
    _effects_from_arg(s)
    s.add_argument("--masses", default="100,200", help="upper masses [kg] (comma-separated)")
    s.add_argument("--sink-speeds", default="0.4,0.6,0.8,1.0,1.2,1.4", help="sink speeds [m/s] (comma-separated)")
    s.add_argument("--currents", default="0,0.5,1,1.5,2,2.39", help="passive currents [A] (comma-separated)")
    s.add_argument("--quiet", action="store_true", help="no progress lines")
    s.set_defaults(func=cmd_drop)

    s = sub.add_parser("demo", help="the main job: campaign on the sim twin with a hidden effect, then the loop")
    s.add_argument("--hidden", default="minor_loss", help="effect hidden in the twin's truth")
    _effects_from_arg(s)
    s.add_argument("--hide-from", action="append", default=[], metavar="PATH",
                   help="load effect plug-ins for the twin's truth only (a .py file or a folder): the "
                        "diagnosis does not consider them, as the library would not know such physics")
    s.add_argument("--out", default=None, help=f"working directory (default {DEMO_DEFAULT_OUT}, replaced on each run "
                                               "when it holds only the demo's earlier output)")
    s.add_argument("--force", action="store_true", help=FORCE_HELP)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_demo)
    return ap


def _one_line(exc: BaseException) -> str:
    """An exception as ``PATH: FAULT`` (OSError) or its first line."""
    if isinstance(exc, OSError):
        fault = exc.strerror or type(exc).__name__
        if exc.filename is not None and exc.filename2 is not None:
            return f"{exc.filename} -> {exc.filename2}: {fault}"
        if exc.filename is not None:
            return f"{exc.filename}: {fault}"
        return str(exc).splitlines()[0] if str(exc) else fault
    if isinstance(exc, UnicodeDecodeError):
        return f"not UTF-8 text ({exc.reason} at byte {exc.start})"
    text = str(exc).strip()
    return " ".join(text.split()) if text else type(exc).__name__


#: the project's bad-input exceptions (and their subclasses), matched by name so that this module
#: need not import the modules that define them
EXPECTED_ERRORS = frozenset({"ConfigError", "DataError", "BagError", "FrameError", "WorkbenchError", "TopicsError",
                             "HwConfigError", "OutputError"})


def _expected(exc: BaseException) -> bool:
    if isinstance(exc, (OSError, UnicodeError, UsageError, outputs.OutputError)):
        return True
    return any(c.__name__ in EXPECTED_ERRORS for c in type(exc).__mro__)


def _interrupt_behind(exc: BaseException) -> KeyboardInterrupt | None:
    """The SIGINT/SIGTERM an exception was raised in the course of (numpy's or numba's extension
    modules turn one that lands while they initialise into ImportError), else None."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _interrupted(prog: str, signum: int) -> int:
    """End a command on SIGINT or SIGTERM: temporaries removed, one line, exit 128 + signal."""
    with outputs.signals_ignored():  # a second Ctrl-C while cleaning up changes nothing
        outputs.discard_pending()
        name = "SIGTERM" if signum == 15 else "SIGINT"
        print(f"{prog}: interrupted ({name}); no partial output left", file=sys.stderr)
    return 128 + signum


def guarded(prog: str, run: Callable[[], int]) -> int:
    """Run a command on the one error path: its deferred outputs renamed into place when it
    succeeds, every temporary removed when it does not; bad input, any OSError or decoding
    failure one line on stderr and exit 2; SIGINT or SIGTERM one line and exit 128 + signal.
    An unforeseen exception is one line and exit 1 (MR_STRUT_TRACEBACK=1 shows its traceback)."""
    restore = outputs.install_signal_handlers()
    outputs.forget_signal()
    try:
        rc = int(run())
        outputs.raise_if_swallowed()
        if rc == 0:
            outputs.commit_pending()
        return rc
    except KeyboardInterrupt as exc:
        return _interrupted(prog, exc.signum if isinstance(exc, outputs.Interrupted) else 2)
    except SystemExit:
        with outputs.signals_ignored():
            outputs.discard_pending()
        raise
    except BrokenPipeError:  # stdout closed (``| head``): stop quietly, as a pipe's reader expects;
        with outputs.signals_ignored():  # files written whole are kept, directories not finished are not
            with contextlib.suppress(outputs.OutputError):
                outputs.commit_pending()
            outputs.discard_pending()
            with contextlib.suppress(OSError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except Exception as exc:
        interrupt = _interrupt_behind(exc)
        received = outputs.signal_received()
        if interrupt is not None or received is not None:
            # the exception followed a SIGINT/SIGTERM: a C extension initialising turns one into
            # ImportError, and a library whose state the interrupt cut in half raises its own
            # error later, with the interrupt no longer in its chain (matplotlib: "Invalid
            # bounding box"); the command was interrupted, and says so
            return _interrupted(prog, interrupt.signum if isinstance(interrupt, outputs.Interrupted)
                                else received if received is not None else 2)
        with outputs.signals_ignored():
            outputs.discard_pending()
            if _expected(exc):
                print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
                return 2
            if os.environ.get("MR_STRUT_TRACEBACK"):
                raise
            print(f"{prog}: internal error: {type(exc).__name__}: {_one_line(exc)} "
                  "(a defect: please report it; MR_STRUT_TRACEBACK=1 shows where)", file=sys.stderr)
        return 1
    finally:
        with outputs.signals_ignored():
            outputs.discard_pending()
            outputs.forget_plans()
            with suppress_broken_pipe():
                sys.stdout.flush()
            interrupts.command_finished()
            restore()


class suppress_broken_pipe:  # noqa: N801 - used as a context manager
    """A closed stdout (``mr-strut ... | head``) is not an error at the end."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, typ: object, exc: object, tb: object) -> bool:
        return isinstance(exc, (BrokenPipeError, ValueError))


def main(argv: Sequence[str] | None = None) -> int:
    restore = outputs.install_signal_handlers()  # from the start: Ctrl-C while the modules load too
    try:
        a = build_parser().parse_args(argv)
        return guarded(f"mr-strut {a.command}", lambda: _run(a))
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, outputs.Interrupted) else 2
        print(f"mr-strut: interrupted ({'SIGTERM' if signum == 15 else 'SIGINT'})", file=sys.stderr)
        return 128 + signum
    finally:
        interrupts.command_finished()
        restore()


if __name__ == "__main__":
    sys.exit(main())
