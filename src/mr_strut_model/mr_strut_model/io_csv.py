"""CSV import/export of runs (docs/formats.md, CSV).

Required columns of a measured run: ``time_s,displacement_m,current_a,p_fluid_pa,p_gas_pa``;
optional ``force_n``, ``current_cmd_a``, ``velocity_m_s``.  An excitation for ``simulate``
needs only ``time_s,displacement_m,current_a``.  Every problem raises :class:`DataError` with one
line naming the file, the column and the row (1-based data row, header excluded).
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .dataset import TestRun, estimate_velocity

MEASURED_REQUIRED = ("time_s", "displacement_m", "current_a", "p_fluid_pa", "p_gas_pa")
EXCITATION_REQUIRED = ("time_s", "displacement_m", "current_a")
OPTIONAL = ("force_n", "current_cmd_a", "velocity_m_s")
# A gauge pressure channel of a working strut reads 0.1 - 21 MPa; a channel whose largest
# magnitude stays below this is in bar or MPa, not Pa (21 MPa = 210 bar).
MIN_PLAUSIBLE_PEAK_PA = 2.0e3
# An MR valve's coil takes a few amperes (the paper's rig: 2.39 A at most, Table 1): a current
# channel above this is in mA.
MAX_PLAUSIBLE_CURRENT_A = 20.0
# The model needs the strut's dynamics sampled (its yield-stress lag is 1.8 ms; rigs log at
# 1-10 kHz): a median sample interval above this is a time base in ms (or us), not s.
MAX_PLAUSIBLE_SAMPLE_INTERVAL_S = 0.02


class DataError(ValueError):
    """Bad input data; the message is one line naming the file and the problem."""


DELIMITERS = (",", ";", "\t")


def _delimiter(line: str) -> str:
    """A header line's delimiter: ``,``, else ``;`` or tab if the line has one."""
    return next((d for d in DELIMITERS if d in line), ",")


def _split(line: str) -> list[str]:
    """A header line's column names."""
    return [h.strip() for h in next(csv.reader([line], delimiter=_delimiter(line)))]


def _open_rows(fh, path: Path) -> tuple[list[str], Iterable[list[str]]]:
    """(header, data rows) of an open CSV file.

    What other labs' tools write besides the documented form is accepted when it cannot be
    misread: a UTF-8 byte-order mark (Excel's "CSV UTF-8"; the file is opened as utf-8-sig),
    comment lines starting with ``#`` before the header (DAQ exports' preambles) and among the
    data rows (event markers; :func:`read_columns` skips them as it skips blank rows), a header
    written as the last such comment (``numpy.savetxt(..., header=...)`` writes ``# time_s,...``)
    when the first uncommented line is not one, and a ``;`` or tab delimiter when the header has
    no comma in it (decimal commas are still refused, cell by cell: ``'0,5' is not a number``).
    """
    commented = ""  # the last comment line that names time_s, without its '#'
    for line in fh:
        text = line.strip()
        if text.startswith("#"):
            if "time_s" in _split(text.lstrip("#")):
                commented = text.lstrip("#")
        elif text:
            break
    else:
        if not commented:
            raise DataError(f"{path}: empty file (no header row)")
        return _split(commented), iter(())
    header = _split(line)
    if "time_s" not in header and commented:
        # the header was a comment and this line is the first data row
        header, rows = _split(commented), csv.reader(itertools.chain([line], fh), delimiter=_delimiter(commented))
    else:
        rows = csv.reader(fh, delimiter=_delimiter(line))
    for k, name in enumerate(header):
        if name and name in header[:k]:
            raise DataError(f"{path}: column {name} appears twice in the header (columns {header.index(name) + 1} "
                            f"and {k + 1})")
    return header, rows


def read_header(path: str | Path) -> list[str]:
    """The header of a CSV file, as :func:`read_columns` reads it (column names, stripped)."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            return _open_rows(fh, path)[0]
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a directory, not a CSV file") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise DataError(f"{path}: not a CSV file ({exc})") from None


def read_columns(path: str | Path, required: Iterable[str],
                 optional: Iterable[str] = OPTIONAL) -> dict[str, np.ndarray]:
    """The required and the present optional columns of a CSV file as float arrays.

    Rows are numbered as data rows (1 = the first row after the header); blank rows are skipped.
    """
    path = Path(path)
    required = tuple(required)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            header, reader = _open_rows(fh, path)
            missing = [c for c in required if c not in header]
            if missing:
                raise DataError(f"{path}: missing column(s) {', '.join(missing)} (header: {','.join(header)})")
            wanted = [c for c in header if c in required or c in tuple(optional)]
            idx = {c: header.index(c) for c in wanted}
            cols: dict[str, list[float]] = {c: [] for c in wanted}
            for row_no, row in enumerate(reader, start=1):
                if not row or all(not cell.strip() for cell in row):
                    continue
                if row[0].lstrip().startswith("#"):
                    continue  # a comment line among the data (an event marker); no number starts with '#'
                if len(row) < len(header):
                    raise DataError(f"{path}: row {row_no} has {len(row)} fields, header has {len(header)}")
                if len(row) > len(header) and any(cell.strip() for cell in row[len(header):]):
                    # a value without a column (a shifted row, a lost header cell): nothing says which
                    # column each value belongs to; empty trailing cells (a trailing delimiter) are fine
                    raise DataError(f"{path}: row {row_no} has {len(row)} fields, header has {len(header)}")
                for c, i in idx.items():
                    cell = row[i].strip()
                    try:
                        v = float(cell)
                    except ValueError:
                        raise DataError(f"{path}: row {row_no} column {c}: '{cell}' is not a number") from None
                    if not math.isfinite(v):
                        raise DataError(f"{path}: row {row_no} column {c}: {cell} is not finite")
                    cols[c].append(v)
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a directory, not a CSV file") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise DataError(f"{path}: not a CSV file ({exc})") from None
    out = {c: np.asarray(v, dtype=float) for c, v in cols.items()}
    n = out["time_s"].size
    if n < 2:
        raise DataError(f"{path}: needs at least 2 data rows, has {n}")
    bad = np.nonzero(np.diff(out["time_s"]) <= 0.0)[0]
    if bad.size:
        r = int(bad[0]) + 2
        t_prev, t_row = out["time_s"][r - 2], out["time_s"][r - 1]
        raise DataError(f"{path}: row {r}: time_s does not increase ({t_prev:g} -> {t_row:g})")
    return out


def check_pressure_units(path: Path, cols: dict[str, np.ndarray]) -> None:
    for c in ("p_fluid_pa", "p_gas_pa"):
        if c in cols:
            peak = float(np.max(np.abs(cols[c])))
            if peak < MIN_PLAUSIBLE_PEAK_PA:
                # 0-21 MPa reads 0-21 in MPa and 0-210 in bar: below 21 either is possible
                unit = "MPa or bar" if peak <= 21.0 else "bar"
                raise DataError(f"{path}: column {c} peaks at {peak:g}: looks like {unit}, expected gauge Pa")


def check_time_units(where: object, time_s: np.ndarray) -> None:
    """Refuse a time base in ms or us (DataError naming ``where``): its median step is too long
    for a sampled strut (``MAX_PLAUSIBLE_SAMPLE_INTERVAL_S``)."""
    if time_s.size < 2:
        return
    dt = float(np.median(np.diff(time_s)))
    if dt > MAX_PLAUSIBLE_SAMPLE_INTERVAL_S:
        raise DataError(f"{where}: time_s steps by {dt:g} (median), {1.0 / dt:.3g} samples per second: looks like "
                        "ms (or us), expected s")


def check_current_units(where: object, current_a: np.ndarray, column: str = "current_a") -> None:
    """Refuse a coil current in mA (DataError naming ``where``)."""
    if current_a.size:
        peak = float(np.max(np.abs(current_a)))
        if peak > MAX_PLAUSIBLE_CURRENT_A:
            raise DataError(f"{where}: {column} reaches {peak:g}: looks like mA, expected A")


def read_run(path: str | Path, kind: str | None = None) -> TestRun:
    """A measured run from CSV (velocity estimated from displacement when absent)."""
    path = Path(path)
    cols = read_columns(path, MEASURED_REQUIRED)
    check_pressure_units(path, cols)
    t = cols["time_s"]
    vel = cols.get("velocity_m_s")
    meta: dict[str, object] = {"source": str(path)}
    if vel is None:
        vel = estimate_velocity(t, cols["displacement_m"])
        meta["velocity_estimated"] = True
    return TestRun(path.stem, t, cols["displacement_m"], vel, cols["current_a"], cols["p_fluid_pa"],
                   cols["p_gas_pa"], cols.get("force_n"), cols.get("current_cmd_a"), kind, meta)


def read_excitation(path: str | Path) -> TestRun:
    """An excitation (time, displacement, current, optional velocity) for ``simulate``."""
    path = Path(path)
    cols = read_columns(path, EXCITATION_REQUIRED, OPTIONAL + ("p_fluid_pa", "p_gas_pa"))
    check_time_units(path, cols["time_s"])
    check_current_units(path, cols["current_a"])
    t = cols["time_s"]
    vel = cols.get("velocity_m_s")
    if vel is None:
        vel = estimate_velocity(t, cols["displacement_m"])
    # measured pressures, when the file has them, only for notes (absolute logged as gauge)
    return TestRun(path.stem, t, cols["displacement_m"], vel, cols["current_a"], cols.get("p_fluid_pa"),
                   cols.get("p_gas_pa"), meta={"source": str(path)})


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write a text file as an output (:func:`..outputs.write_text`): complete or not at all,
    with the user's umask, never over an input or an existing file (unless the command line's
    ``--force`` plan for it says so)."""
    from .outputs import write_text

    write_text(path, text)


def columns_text(columns: dict[str, np.ndarray]) -> str:
    """Equal-length columns as CSV text (header line, full float precision)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[c], dtype=float) for c in names])
    lines = [",".join(names)]
    lines.extend(",".join(repr(float(v)) for v in row) for row in data)
    return "\n".join(lines) + "\n"


def write_columns(path: str | Path, columns: dict[str, np.ndarray]) -> None:
    """Write equal-length columns as CSV (full float precision), atomically.  A command's output
    follows the command line's plan for it (new, never over an input); a library caller's
    existing file is replaced."""
    from .outputs import write_text

    write_text(path, columns_text(columns), replace=True)


def write_run(path: str | Path, run: TestRun) -> None:
    cols: dict[str, np.ndarray] = {
        "time_s": run.time_s, "displacement_m": run.displacement_m, "current_a": run.current_a,
        "velocity_m_s": run.velocity_m_s,
    }
    for name, arr in (("p_fluid_pa", run.p_fluid_pa), ("p_gas_pa", run.p_gas_pa), ("force_n", run.force_n),
                      ("current_cmd_a", run.current_cmd_a)):
        if arr is not None:
            cols[name] = arr
    write_columns(path, cols)
