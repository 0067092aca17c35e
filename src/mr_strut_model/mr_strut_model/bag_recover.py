"""Rescuing an interrupted recording: ``NAME.partial`` (or ``NAME.recovering``) into a bag.

A BagWriter killed hard leaves its work directory: an MCAP file without summary or footer,
whose complete chunks are on disk, and ``recording.json`` with the target path and custom_data.
:func:`.bag_read.read_bag` already reads such a directory (the torn file is streamed by
:mod:`.bag_storage`); :func:`recover_bag` copies what it holds into a complete bag.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from .bag_common import RECOVERING_SUFFIX, WORK_SUFFIXES, BagError, read_recording_file
from .bag_read import read_bag
from .bag_write import BagWriter


def recover_bag(source: str | os.PathLike[str], target: str | os.PathLike[str] | None = None, *,
                remove_partial: bool = False) -> Path:
    """Turn an interrupted recording (``NAME.partial``) into a complete bag.

    Every message in the complete MCAP chunks is copied, with its topics, QoS and the
    recording's custom_data (plus ``recovered_from``), into ``target`` (default: the path the
    recorder was writing to).  The partial directory is removed only with ``remove_partial``.
    """
    src = Path(source)
    contents = read_bag(src)
    if target is None:
        rec = read_recording_file(src if src.name.endswith(WORK_SUFFIXES) else src.parent)
        if not rec.get("target"):
            raise BagError(f"{src}: no recorded target path; pass target=")
        target = rec["target"]
    custom = dict(contents.custom_data)
    custom["recovered_from"] = str(src)
    with contents:
        out = BagWriter(target, custom, work_suffix=RECOVERING_SUFFIX)
        try:
            for info in contents.topics.values():
                msgdef = info.msgdef if info.msgdef_format == "ros2msg" else None
                out.add_topic(info.name, info.msgtype, qos=list(info.offered_qos) or None, msgdef=msgdef)
            for m in contents.messages():
                out.write(m.topic, m.timestamp_ns, m.data)
        except BaseException:
            out.abort()
            raise
        out.close()
    if remove_partial and src.name.endswith(WORK_SUFFIXES):
        shutil.rmtree(src)
    return out.path


__all__ = ["recover_bag"]
