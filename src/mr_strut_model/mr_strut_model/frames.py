"""Layout of the self-describing sample blocks on ``daq/frames`` and ``model/frames``.

Each message is a std_msgs/Float64MultiArray holding N samples of C channels, channel-major
(``data[c * N + s]``).  ``layout.dim[0]`` describes the channels: its label is
``"channels:" + ",".join(labels)`` (every label ends in its unit, e.g. ``p_fluid_pa``), size C,
stride C*N; ``layout.dim[1]`` has label ``"samples"``, size N, stride N.  Every block carries
absolute time (``time_s``, seconds since the epoch) and a running ``sample_index`` per sample,
so a lost message shows as a jump in the index.

This module is ROS-free: it packs to / unpacks from (dims, data) where dims is a list of
(label, size, stride) tuples; the nodes copy those into the message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DAQ_CHANNELS: tuple[str, ...] = (
    "time_s", "sample_index", "displacement_m", "velocity_m_s", "current_a", "current_cmd_a",
    "p_fluid_pa", "p_gas_pa", "force_n", "x_demand_m",
)
MODEL_CHANNELS: tuple[str, ...] = (
    "time_s", "sample_index", "p_fluid_model_pa", "p_gas_model_pa", "force_model_n",
    "p_fluid_resid_pa", "p_gas_resid_pa", "force_resid_n",
)
STATE_CHANNELS: tuple[str, ...] = (
    "time_s", "sample_index", "tau_y_pa", "q_m3_s", "p1_abs_pa", "p2_abs_pa", "displacement_m",
    "velocity_m_s", "dp_pa",
)
PREFIX = "channels:"


class FrameError(ValueError):
    """A frame whose layout or labels are wrong; message names the problem in one line."""


@dataclass(frozen=True)
class Block:
    """One unpacked frame: labels and a (C, N) array."""

    labels: tuple[str, ...]
    data: np.ndarray
    sample_major: bool = False  # the message's data was sample-major (samples dim first)

    def __getitem__(self, label: str) -> np.ndarray:
        try:
            return self.data[self.labels.index(label)]
        except ValueError:
            raise FrameError(f"frame has no channel '{label}' (has {', '.join(self.labels)})") from None

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[1])


def pack(labels: tuple[str, ...] | list[str], data: np.ndarray) -> tuple[list[tuple[str, int, int]], np.ndarray]:
    """(dims, flat data) for a (C, N) block with these channel labels."""
    arr = np.asarray(data, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != len(labels):
        raise FrameError(f"pack: data shape {arr.shape} does not match {len(labels)} labels")
    c, n = arr.shape
    dims = [(PREFIX + ",".join(labels), c, c * n), ("samples", n, n)]
    return dims, np.ascontiguousarray(arr).reshape(-1)


def _channel_labels(label: str) -> tuple[str, ...] | None:
    """The channel labels a layout dim's label names, or None if it names none: ``channels:a,b``
    (this layout), or a bare comma-separated list ``a,b`` (how another writer may say it)."""
    prefixed = label.startswith(PREFIX)
    text = label[len(PREFIX):] if prefixed else label
    if not prefixed and "," not in text:
        return None
    labels = tuple(part.strip() for part in text.split(","))
    return labels if all(labels) else None


def unpack(dims: list[tuple[str, int, int]], data: np.ndarray, expected: tuple[str, ...] | None = None,
           where: str = "frame") -> Block:
    """Check a frame's layout and return its block; ``expected`` labels must all be present.

    Besides this module's layout (channels dim first, ``channels:`` + labels, then ``samples``)
    a frame is read as other writers of self-describing blocks may lay it out, where that cannot
    be misread: labels without the ``channels:`` prefix (two or more, comma-separated), any
    label on the samples dim, the samples dim first (sample-major data: the strides say which
    order the data has), or a single channels dim (one sample per message).
    """
    arr = np.asarray(data, dtype=np.float64)
    if len(dims) == 1:
        lab0, c, s0 = dims[0]
        labels = _channel_labels(lab0)
        if labels is None or len(labels) != c or s0 != c:
            raise FrameError(f"{where}: layout has 1 dim '{lab0[:30]}' ({c},{s0}): expected 2 dims "
                             "(channels, samples), or 1 channels dim of stride = size")
        dims = [dims[0], ("samples", 1, 1)]
    if len(dims) != 2:
        raise FrameError(f"{where}: layout has {len(dims)} dims, expected 2 (channels, samples)")
    (lab0, c0, s0), (lab1, c1, s1) = dims
    l0, l1 = _channel_labels(lab0), _channel_labels(lab1)
    if (l0 is None) == (l1 is None):
        raise FrameError(f"{where}: layout labels '{lab0[:30]}', '{lab1[:30]}' are not 'channels:...', 'samples'")
    sample_major = l0 is None
    labels, c, n = (l1, c1, c0) if sample_major else (l0, c0, c1)
    if len(labels) != c or s0 != c * n or s1 != (c if sample_major else n):
        raise FrameError(f"{where}: layout sizes/strides ({c0},{s0}),({c1},{s1}) inconsistent with "
                         f"{len(labels)} labels")
    if arr.size != c * n:
        raise FrameError(f"{where}: {arr.size} values, layout says {c} x {n}")
    if expected:
        missing = [lab for lab in expected if lab not in labels]
        if missing:
            raise FrameError(f"{where}: missing channels {', '.join(missing)}")
    block = arr.reshape(n, c).T if sample_major else arr.reshape(c, n)
    return Block(labels, np.ascontiguousarray(block), sample_major)
