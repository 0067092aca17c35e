"""``mr-strut simulate --out DIR``: a prediction written as a rosbag2 bag the workbench reads back.

The bag holds one ``/strut/daq/frames`` topic in the layout of :mod:`.frames` (blocks of up to
``FRAME_SAMPLES`` samples, as many as divide the run, since every frame of a topic has one layout;
the channels the workbench needs and the model's predicted
``p_fluid_pa, p_gas_pa, force_n``), so a simulated test can be inspected, validated, diagnosed
and replayed like a recorded one.  The bag's custom_data says what made it (``generator``,
``params``, ``effects``, ``source``).  Written atomically: into a hidden sibling first, renamed
onto ``DIR`` when complete; an existing ``DIR`` is refused, never overwritten.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from . import frames
from .bagio import FLOAT64_MULTIARRAY, BagWriter, encode_float64_multiarray
from .io_csv import DataError

FRAME_SAMPLES = 10
CHANNELS = ("time_s", "sample_index", "displacement_m", "velocity_m_s", "current_a", "p_fluid_pa", "p_gas_pa",
            "force_n")
TOPIC = "/strut/daq/frames"


def refuse_existing(path: str | os.PathLike[str]) -> None:
    """Raise DataError if the output bag ``path`` exists (simulate never overwrites a bag)."""
    if Path(path).exists():
        raise DataError(f"{path}: exists; simulate writes a new bag and never overwrites one")


def write_prediction_bag(path: str | os.PathLike[str], columns: dict[str, np.ndarray], start_time_s: float,
                         custom_data: dict[str, object]) -> None:
    """Write ``columns`` (``CHANNELS`` but ``sample_index``, equal lengths; time relative [s]) as a bag.

    ``start_time_s`` [s since the epoch] makes the frames' absolute time (and receive stamps).
    """
    target = Path(path)
    refuse_existing(target)
    n = int(np.asarray(columns["time_s"]).size)
    block = np.vstack([np.asarray(columns["time_s"], float) + start_time_s, np.arange(n, dtype=float)]
                      + [np.asarray(columns[c], float) for c in CHANNELS[2:]])
    per = max(d for d in range(1, FRAME_SAMPLES + 1) if n % d == 0)
    tmp = target.with_name(f".{target.name}.simulating")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with BagWriter(tmp, {k: v if isinstance(v, str) else json.dumps(v) for k, v in custom_data.items()}) as w:
            w.add_topic(TOPIC, FLOAT64_MULTIARRAY, qos="reliable")
            stamps, payloads = [], []
            for k0 in range(0, n, per):
                blk = block[:, k0:k0 + per]
                dims, flat = frames.pack(CHANNELS, blk)
                stamps.append(int(round(blk[0, -1] * 1e9)))  # received when its last sample is taken
                payloads.append(encode_float64_multiarray(dims, flat))
            w.write_many(TOPIC, stamps, payloads)
        os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(tmp.with_name(tmp.name + ".partial"), ignore_errors=True)
        raise
