"""Run every benchmark under bench/ in turn (``make bench``) and write ``docs/benchmarks.md``.

Each benchmark measures itself against a baseline in the same process and prints its own
ratios. This script streams that output to the terminal, and then writes the page: the machine,
the date, and per benchmark its exit status, wall time, the lines that state a ratio against its
baseline, a target or a verdict, and its full output. The page is generated, never edited by
hand, so the project's speed figures all come from one place.

Usage: python bench/run_all.py [--out FILE] [NAME ...]   (NAME: e.g. bench_model; default all)
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_OUT = ROOT / "docs" / "benchmarks.md"
# lines of a benchmark's output that carry its headline figures
HEADLINE = re.compile(r"ratio|baseline|x real time|target|PASS|FAIL|\bmet\b", re.IGNORECASE)
MAX_OUTPUT_LINES = 80


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def purpose(name: str) -> str:
    """The first line of a benchmark's docstring: what it measures."""
    import ast

    doc = ast.get_docstring(ast.parse((HERE / f"{name}.py").read_text())) or ""
    return doc.splitlines()[0].rstrip(".") if doc else ""


def run_one(script: Path) -> tuple[int, float, str]:
    """(exit status, wall seconds, output) of one benchmark, its output echoed as it comes."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines = []
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        lines.append(line)
    return proc.wait(), time.perf_counter() - t0, "".join(lines)


def page(results: list[tuple[str, int, float, str]], started: datetime.datetime, subset: bool = False) -> str:
    out = [
        "# Benchmarks",
        "",
        "Written by `make bench` (`bench/run_all.py`); regenerate it rather than edit it. Each",
        "benchmark runs side by side with its own baseline in the same process and reports the",
        "ratio. The figures hold for the machine below and for how loaded it was at the time.",
        "",
        f"- machine: {cpu_model()}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}",
        f"- Python {platform.python_version()}",
        f"- date: {started:%Y-%m-%d %H:%M} UTC",
        *([f"- a subset of the benchmarks: `python bench/run_all.py {' '.join(r[0] for r in results)}`; "
           "`make bench` runs them all"] if subset else []),
        "",
        "| benchmark | measures | status | wall time |",
        "|---|---|---|---|",
    ]
    for name, rc, wall, _ in results:
        out.append(f"| [{name}](#{name}) | {purpose(name)} | {'ok' if rc == 0 else f'failed ({rc})'} | {wall:.0f} s |")
    for name, _rc, _wall, text in results:
        lines = text.rstrip("\n").splitlines()
        heads = [ln.strip() for ln in lines if HEADLINE.search(ln)]
        out += ["", f"## {name}", ""]
        out += [f"- `{h}`" for h in heads] or ["- (no ratio line printed)"]
        shown = lines[-MAX_OUTPUT_LINES:]
        out += ["", "<details><summary>output"
                + (f" (last {MAX_OUTPUT_LINES} lines)" if len(lines) > MAX_OUTPUT_LINES else "")
                + "</summary>", "", "```", *shown, "```", "", "</details>"]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="benchmarks to run (default: every bench_*.py)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="the page to write (default docs/benchmarks.md)")
    a = ap.parse_args(argv)
    scripts = sorted(HERE.glob("bench_*.py"))
    if a.names:
        wanted = {n.removesuffix(".py") for n in a.names}
        unknown = wanted - {s.stem for s in scripts}
        if unknown:
            print(f"run_all: no benchmark named {', '.join(sorted(unknown))}", file=sys.stderr)
            return 2
        scripts = [s for s in scripts if s.stem in wanted]
    started = datetime.datetime.now(datetime.UTC)
    results = []
    for script in scripts:
        print(f"\n=== {script.name} ===", flush=True)
        rc, wall, text = run_one(script)
        results.append((script.stem, rc, wall, text))
    out = Path(a.out)
    tmp = out.with_name(f".{out.name}.tmp")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_text(page(results, started, subset=bool(a.names)))
    os.replace(tmp, out)
    failed = [n for n, rc, _, _ in results if rc != 0]
    print(f"\nwrote {out}" + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
