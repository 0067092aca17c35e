"""``mr-strut simulate --out DIR``: a prediction written as a rosbag2 bag the workbench reads back.

The bag holds one ``/strut/daq/frames`` topic in the layout of :mod:`.frames` (blocks of up to
``FRAME_SAMPLES`` samples, as many as divide the run, since every frame of a topic has one layout;
the channels the workbench needs and the model's predicted
``p_fluid_pa, p_gas_pa, force_n``), so a simulated test can be inspected, validated, diagnosed
and replayed like a recorded one.  The bag's custom_data says what made it (``generator``,
``params``, ``effects``, ``source``).  Written as an output of :mod:`.outputs`: the bag is made
as ``NAME`` inside a hidden temporary beside ``DIR`` (so its storage file is ``NAME.mcap``, as
``metadata.yaml`` lists it) and moved onto ``DIR`` when complete; an existing ``DIR`` is refused,
and replaced only with ``--force`` when it is simulate's own earlier bag (its custom_data
``generator``) holding nothing else.
"""

from __future__ import annotations

import json
import os

import numpy as np

from . import frames, outputs
from .bagio import FLOAT64_MULTIARRAY, BagWriter, encode_float64_multiarray

FRAME_SAMPLES = 10
CHANNELS = ("time_s", "sample_index", "displacement_m", "velocity_m_s", "current_a", "p_fluid_pa", "p_gas_pa",
            "force_n")
TOPIC = "/strut/daq/frames"


def write_prediction_bag(path: str | os.PathLike[str], columns: dict[str, np.ndarray], start_time_s: float,
                         custom_data: dict[str, object]) -> None:
    """Write ``columns`` (``CHANNELS`` but ``sample_index``, equal lengths; time relative [s]) as a bag.

    ``start_time_s`` [s since the epoch] makes the frames' absolute time (and receive stamps).
    ``custom_data['generator']`` and the manifest inside the bag (its files' SHA-256) are what
    ``--force`` recognises the bag by.
    """
    generator = str(custom_data.get("generator", "mr-strut simulate"))
    stage = outputs.stage_directory(path, marker="simulate", owner=outputs.owned_bag(generator, manifest="simulate"),
                                    create=False, command="simulate")
    n = int(np.asarray(columns["time_s"]).size)
    block = np.vstack([np.asarray(columns["time_s"], float) + start_time_s, np.arange(n, dtype=float)]
                      + [np.asarray(columns[c], float) for c in CHANNELS[2:]])
    per = max(d for d in range(1, FRAME_SAMPLES + 1) if n % d == 0)
    w = BagWriter(stage.path, {k: v if isinstance(v, str) else json.dumps(v) for k, v in custom_data.items()})
    try:
        w.add_topic(TOPIC, FLOAT64_MULTIARRAY, qos="reliable")
        stamps, payloads = [], []
        for k0 in range(0, n, per):
            blk = block[:, k0:k0 + per]
            dims, flat = frames.pack(CHANNELS, blk)
            stamps.append(int(round(blk[0, -1] * 1e9)))  # received when its last sample is taken
            payloads.append(encode_float64_multiarray(dims, flat))
        w.write_many(TOPIC, stamps, payloads)
        w.close()
    except BaseException:
        w.abort()
        stage.discard()
        raise
    stage.commit()
