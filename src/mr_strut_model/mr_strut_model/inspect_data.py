"""``mr-strut inspect PATH``: what a bag, a CSV run or a directory of runs holds.

:func:`inspect_path` returns a JSON-ready dict; :func:`format_inspection` renders it as text.

* Bag (any form :func:`.bagio.read_bag` accepts): storage, metadata version, files, topics with
  type, message count (storage and metadata.yaml), rate and QoS, duration, custom_data, the
  reader's notes, and for every frames topic (Float64MultiArray in the :mod:`.frames` layout)
  its channels and the gaps in its running ``sample_index`` (missing samples = lost frames).
* CSV run (header ``time_s,displacement_m,current_a,p_fluid_pa,p_gas_pa`` required; ``force_n``,
  ``current_cmd_a`` optional): rows, columns, duration, sample rate and gaps in ``time_s``.
* Directory of runs: each bag and CSV in it, one level deep.

Every problem raises :class:`.io_csv.DataError` (bags: its subclass :class:`.bagio.BagError`)
with one line naming the file; the CLI maps that to exit status 2.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from .bagio import (
    FLOAT64_MULTIARRAY,
    METADATA_FILE,
    RECORDING_FILE,
    STORAGE_SUFFIXES,
    WORK_SUFFIXES,
    BagContents,
    BagError,
    FrameSeries,
    frame_series,
    read_bag,
)
from .gaps import GAP_FACTOR  # an interval over this many median intervals is a gap in time
from .io_csv import MEASURED_REQUIRED, OPTIONAL, DataError, read_columns, read_header
from .workbench.standard_topics import TopicsError, find_topics, frames_topics

__all__ = ["DataError", "BagError", "inspect_path", "inspect_bag", "inspect_csv", "format_inspection",
           "GAP_FACTOR"]


def _split_bag_dir(path: Path) -> bool:
    """A directory of storage files that belong to one split bag (``NAME_0.mcap``, ``NAME_1.mcap``
    ... with one common NAME) rather than a directory of separate runs."""
    files = [x for x in path.iterdir() if x.is_file() and x.suffix in STORAGE_SUFFIXES]
    if not files:
        return False
    stems = {m.group(1) if (m := re.fullmatch(r"(.*)_\d+", x.stem)) else None for x in files}
    return len(stems) == 1 and None not in stems


def _is_bag(path: Path) -> bool:
    if path.is_file():
        return path.suffix in STORAGE_SUFFIXES or path.name == METADATA_FILE
    return ((path / METADATA_FILE).exists() or (path / RECORDING_FILE).exists()
            or path.name.endswith(WORK_SUFFIXES) or _split_bag_dir(path))


def inspect_path(path: str | os.PathLike[str], *, strict: bool = True) -> dict[str, Any]:
    """Inspect a bag, a CSV run or a directory of runs.

    With ``strict`` (the CLI's default) the first unreadable run of a directory raises; without,
    it is listed with its error and the others are still inspected.

    Raises:
        DataError: (or BagError) one line naming the file and the problem.
    """
    p = Path(path)
    if not p.exists():
        raise DataError(f"{p}: no such file or directory")
    if p.is_file() and p.suffix.lower() == ".csv":
        return inspect_csv(p)
    if _is_bag(p):
        return inspect_bag(p)
    if p.is_file():
        raise DataError(f"{p}: not a bag (.mcap, .db3, bag directory) or a CSV run")
    runs: list[dict[str, Any]] = []
    errors: list[str] = []
    for child in sorted(p.iterdir(), key=lambda x: x.name):
        if child.name.startswith("."):
            continue
        if not ((child.is_file() and child.suffix.lower() == ".csv") or _is_bag(child)):
            continue
        try:
            runs.append(inspect_path(child, strict=strict))
        except DataError as exc:
            if strict:
                raise
            errors.append(str(exc))
            runs.append({"kind": "error", "path": str(child), "error": str(exc)})
    if not runs:
        raise DataError(f"{p}: no bags or CSV runs in this directory")
    return {"kind": "directory", "path": str(p), "runs": runs, "errors": errors}


def inspect_csv(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Rows, columns, duration, rate and time gaps of a measured-run CSV."""
    p = Path(path)
    cols = read_columns(p, MEASURED_REQUIRED, OPTIONAL)
    check = _workbench_check(p)
    header = [h for h in read_header(p) if h]  # (a trailing delimiter gives an unnamed column)
    t = cols["time_s"]
    dt = np.diff(t)
    median_dt = float(np.median(dt))
    gaps = np.flatnonzero(dt > GAP_FACTOR * median_dt)
    missing = int(np.sum(np.rint(dt[gaps] / median_dt) - 1)) if gaps.size else 0
    return {
        "kind": "csv",
        "path": str(p),
        "rows": int(t.size),
        "columns": header,
        "optional_columns": [c for c in OPTIONAL if c in header],
        "ignored_columns": [c for c in header if c not in MEASURED_REQUIRED and c not in OPTIONAL],
        "start_time_s": float(t[0]),
        "duration_s": float(t[-1] - t[0]),
        "rate_hz": 1.0 / median_dt if median_dt > 0 else None,
        "time_gaps": int(gaps.size),
        "missing_samples": missing,
        "largest_gap_s": float(dt[gaps].max()) if gaps.size else None,
        "first_gap_at_s": float(t[gaps[0]]) if gaps.size else None,
        "workbench_run": check[0] or "usable",
        "tests": check[1],
    }


def _frames_report(bag: BagContents, topic: str, stamps: np.ndarray, payloads: list[bytes]) -> dict[str, Any] | None:
    """Channels and sample-index gaps of a frames topic; None if it is not in the frames layout."""
    from .bagio import decode_float64_multiarray

    where = f"{bag.path} {topic}"
    groups: dict[int, list[int]] = {}
    for i, data in enumerate(payloads):
        groups.setdefault(len(data), []).append(i)
    # The rig's model/frames, model/state and controller/status carry as many samples per
    # message as were ready (a varying block size, same channels): each size is decoded as one
    # batch (a message's size fixes its layout) and the samples put back in message order.
    parts = []
    for idx in groups.values():
        batch = decode_float64_multiarray([payloads[i] for i in idx], stamps[idx], where=where,
                                          typestore=bag.typestore)
        labels = batch.dims[0][0] if batch.dims else ""
        if not labels.startswith("channels:"):
            return None
        parts.append((idx, frame_series(batch, where=where)))
    channels = parts[0][1].labels
    if any(series.labels != channels for _, series in parts):
        raise BagError(f"{where}: messages with different channels")
    sizes = {series.samples_per_frame for _, series in parts}
    if len(parts) == 1:
        series = parts[0][1]
    else:
        blocks: list[np.ndarray] = [np.empty(0)] * len(payloads)
        for idx, part in parts:
            n = part.samples_per_frame
            for j, i in enumerate(idx):
                blocks[i] = part.data[:, j * n:(j + 1) * n]
        series = FrameSeries(stamps, channels, sizes.pop() if len(sizes) == 1 else 0,
                             np.concatenate(blocks, axis=1))
    report: dict[str, Any] = {"topic": topic, "frames": series.n_frames,
                              "samples_per_frame": series.samples_per_frame or None,
                              "samples": series.n_samples, "channels": list(series.labels)}
    if len(sizes) > 1:
        report["samples_per_frame_range"] = [min(sizes), max(sizes)]
    if "sample_index" in series.labels:
        report.update(series.sample_index_gaps())
        report["lost_frames_est"] = (int(round(report["missing_samples"] / series.samples_per_frame))
                                     if series.samples_per_frame else 0)
    if "time_s" in series.labels and series.n_samples > 1:
        # time_s is absolute (~1.7e9 s, float64 steps of ~2e-7 s): use the span, not sample steps
        span = float(series["time_s"][-1] - series["time_s"][0])
        steps = (report["last_index"] - report["first_index"]) if "last_index" in report else series.n_samples - 1
        report["sample_rate_hz"] = steps / span if span > 0 and steps > 0 else None
        report["time_span_s"] = span
    return report


def inspect_bag(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Everything :func:`inspect_path` reports about one bag."""
    with read_bag(path) as bag:
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        frame_topics = [t.name for t in bag.topics.values() if t.msgtype == FLOAT64_MULTIARRAY and t.count]
        raw: dict[str, tuple[list[int], list[bytes]]] = {t: ([], []) for t in frame_topics}
        for m in bag.messages():
            if m.topic not in first:
                first[m.topic] = m.timestamp_ns
            last[m.topic] = m.timestamp_ns
            if m.topic in raw:
                raw[m.topic][0].append(m.timestamp_ns)
                raw[m.topic][1].append(m.data)
        frames: list[dict[str, Any]] = []
        for topic in frame_topics:
            stamps, payloads = raw.pop(topic)
            try:
                rep = _frames_report(bag, topic, np.asarray(stamps, dtype=np.int64), payloads)
            except BagError as exc:
                bag.notes.append(f"{topic}: not readable as frames: {exc}")
                continue
            if rep is not None:
                frames.append(rep)
        topics = []
        run_from = _workbench_run(bag.topics, str(bag.path))
        tests: list[dict[str, Any]] = []
        if run_from.startswith("from "):
            refused, tests = _workbench_check(Path(path))
            run_from += f"; {refused}" if refused else ""
        for t in bag.topics.values():
            span = (last[t.name] - first[t.name]) if t.name in first else 0
            topics.append({
                "name": t.name, "type": t.msgtype, "count": t.count, "metadata_count": t.metadata_count,
                "serialization_format": t.serialization_format,
                "rate_hz": (t.count - 1) * 1e9 / span if t.count > 1 and span > 0 else None,
                "first_time_ns": first.get(t.name), "last_time_ns": last.get(t.name),
                "qos": t.qos_summary(),
            })
        return {
            "kind": "bag", "path": str(bag.path), "layout": bag.layout, "storage": bag.storage,
            "version": bag.version, "files": [str(f) for f in bag.files],
            "compression": {"format": bag.compression_format, "mode": bag.compression_mode},
            "ros_distro": bag.ros_distro, "message_count": bag.message_count,
            "start_time_ns": bag.start_time_ns, "end_time_ns": bag.end_time_ns,
            "duration_s": bag.duration_s, "custom_data": dict(bag.custom_data), "topics": topics,
            "frames": frames, "workbench_run": run_from, "tests": tests, "notes": list(bag.notes),
        }


def _workbench_check(path: Path) -> tuple[str, list[dict[str, Any]]]:
    """What ``validate`` / ``diagnose`` would make of this file's run: ("", the tests they would
    recognise in it) if they take it, else ("refused: <why>", []) (the loader's own one-line
    reason, without the path).  Each test: name, kind, start_s, duration_s and why (what the
    segmentation saw, or that the bag's metadata said so)."""
    from .workbench.loading import WorkbenchError, load_source  # (loading imports much of the package)
    from .workbench.segment import segment_run

    try:
        runs = load_source(path, denoise_displacement=False)
    except (WorkbenchError, DataError) as exc:  # BagError is a DataError
        return "refused: " + str(exc).removeprefix(f"{path}: "), []
    tests = []
    for run in runs:
        declared = run.kind is not None or isinstance(run.meta.get("test_kind"), str)
        for piece in segment_run(run):
            tests.append({"name": piece.name, "kind": piece.kind, "start_s": float(piece.time_s[0]),
                          "duration_s": piece.duration_s,
                          "why": "the recording's metadata says so" if declared else str(piece.meta.get("why", ""))})
    return "", tests


def _workbench_run(topics: dict[str, Any], where: str) -> str:
    """Where the workbench takes this bag's run from (``workbench.loading.bagio_runs``), or why it cannot."""
    frames = frames_topics(topics)
    if frames:
        return f"from {frames[0]}"
    try:
        roles = find_topics(topics, where)
    except TopicsError as exc:
        return "none: " + str(exc).removeprefix(f"{where}: ")
    if roles is None:
        return ("none: no daq/frames topic, nor the standard topics (joint_states, pressure/fluid, pressure/gas, "
                "current/command)")
    return "from the standard topics " + ", ".join(roles.values()) + " (no daq/frames)"


def _fmt_rate(rate: float | None) -> str:
    if rate is None:
        return "-"
    return f"{rate:.4g} Hz"


def _qos_text(qos: list[dict[str, Any]]) -> str:
    if not qos:
        return "-"
    return "; ".join(f"{q['reliability']}/{q['durability']}" for q in qos)


def _indent(text: str, prefix: str = "  ") -> str:
    return "\n".join(prefix + line if line else line for line in text.splitlines())


def _tests_lines(info: dict[str, Any]) -> list[str]:
    tests = info.get("tests") or []
    if not tests:
        return []
    out = [f"  tests recognised: {len(tests)}"]
    out += [f"    {t['kind']:<14} at {t['start_s']:.6g} s for {t['duration_s']:.3g} s: {t['why']}" for t in tests]
    return out


def format_inspection(info: dict[str, Any]) -> str:
    """Human-readable text of an :func:`inspect_path` result."""
    kind = info.get("kind")
    if kind == "directory":
        parts = [f"{info['path']}: directory of {len(info['runs'])} run(s)"]
        parts += [_indent(format_inspection(run)) for run in info["runs"]]
        return "\n".join(parts)
    if kind == "error":
        return f"{info['path']}: ERROR {info['error']}"
    if kind == "csv":
        lines = [
            f"{info['path']}: CSV run, {info['rows']} rows, {info['duration_s']:.6g} s, "
            f"{_fmt_rate(info['rate_hz'])}",
            f"  columns: {', '.join(info['columns'])}",
        ]
        if info["ignored_columns"]:
            lines.append(f"  ignored columns: {', '.join(info['ignored_columns'])}")
        if info["time_gaps"]:
            lines.append(f"  gaps in time: {info['time_gaps']} (about {info['missing_samples']} samples missing, "
                         f"largest {info['largest_gap_s']:.6g} s, first at t = {info['first_gap_at_s']:.6g} s)")
        else:
            lines.append("  gaps in time: none")
        if info.get("workbench_run"):
            lines.append(f"  workbench run: {info['workbench_run']}")
        lines += _tests_lines(info)
        return "\n".join(lines)
    if kind != "bag":
        return str(info)
    comp = info["compression"]
    comp_text = f", {comp['mode']} compression {comp['format']}" if comp.get("mode") else ""
    version = f"v{info['version']}" if info["version"] is not None else "no metadata version"
    lines = [
        f"{info['path']}: rosbag2 {info['layout'].replace('_', ' ')}, {info['storage']}, {version}"
        f"{comp_text}, {len(info['files'])} file(s)",
        f"  {info['message_count']} messages, {info['duration_s']:.6g} s"
        + (f", from {info['start_time_ns']} ns" if info["start_time_ns"] is not None else ""),
    ]
    if info["topics"]:
        width = max(len(t["name"]) for t in info["topics"])
        twidth = max(len(t["type"]) for t in info["topics"])
        lines.append("  topics:")
        for t in info["topics"]:
            meta = "" if t["metadata_count"] in (None, t["count"]) else f" (metadata.yaml: {t['metadata_count']})"
            lines.append(f"    {t['name']:<{width}}  {t['type']:<{twidth}}  {t['count']:>8}{meta}  "
                         f"{_fmt_rate(t['rate_hz']):>11}  qos {_qos_text(t['qos'])}")
    else:
        lines.append("  topics: none")
    for fr in info["frames"]:
        lines.append(f"  frames {fr['topic']}: {fr['frames']} x {fr['samples_per_frame']} samples, "
                     f"channels {', '.join(fr['channels'])}")
        if "sample_rate_hz" in fr:
            lines.append(f"    sample rate {_fmt_rate(fr['sample_rate_hz'])} over {fr['time_span_s']:.6g} s")
        if "missing_samples" in fr:
            if fr["gaps"] or fr["repeated_or_backwards"]:
                lines.append(f"    sample_index {fr['first_index']}..{fr['last_index']}: {fr['missing_samples']} "
                             f"missing in {fr['gaps']} gap(s) (~{fr['lost_frames_est']} frames lost), "
                             f"{fr['repeated_or_backwards']} repeated/backwards")
            else:
                lines.append(f"    sample_index {fr['first_index']}..{fr['last_index']}: no gaps")
        else:
            lines.append("    no sample_index channel: gaps cannot be checked")
    if info.get("workbench_run"):
        lines.append(f"  workbench run: {info['workbench_run']}")
    lines += _tests_lines(info)
    if info["custom_data"]:
        lines.append("  custom_data:")
        for key, value in sorted(info["custom_data"].items()):
            one = value.strip()
            text = one if "\n" not in one and len(one) <= 100 else (
                (one.splitlines()[0][:80] if one else "") + f" ... ({len(value)} chars)")
            lines.append(f"    {key}: {text}")
    for note in info["notes"]:
        lines.append(f"  note: {note}")
    return "\n".join(lines)
