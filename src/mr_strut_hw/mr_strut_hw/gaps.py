"""Counting lost samples in a stream of daq/frames blocks by their running sample_index (ROS-free)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class GapCounter:
    frames: int = 0
    samples: int = 0
    gaps: int = 0               # jumps forward in the index (one per lost stretch)
    samples_missing: int = 0    # samples inside those jumps
    out_of_order: int = 0       # frames whose first index is not after the previous frame's last
    first_index: int | None = None
    last_index: int | None = None
    bad_frames: int = 0         # frames that did not unpack
    missing_at_start: int = 0   # samples before the first one seen (acquisition starts at index 0)

    def add(self, sample_index: np.ndarray) -> int:
        """Account one frame's sample indices; returns the samples found missing before it."""
        idx = np.asarray(sample_index)
        if idx.size == 0:
            return 0
        first, last = int(idx[0]), int(idx[-1])
        missing = 0
        if self.last_index is None:
            self.first_index = first
            self.missing_at_start = max(0, first)
        elif first > self.last_index + 1:
            missing = first - self.last_index - 1
            self.gaps += 1
            self.samples_missing += missing
        elif first <= self.last_index:
            self.out_of_order += 1
        inner = np.diff(idx)
        if inner.size and np.any(inner != 1):  # a frame with a hole inside
            holes = inner[inner > 1] - 1
            self.gaps += int(holes.size)
            self.samples_missing += int(holes.sum())
            missing += int(holes.sum())
        self.frames += 1
        self.samples += int(idx.size)
        self.last_index = max(last, self.last_index if self.last_index is not None else last)
        return missing

    def summary(self) -> dict[str, int | None]:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.summary(), sort_keys=True)
