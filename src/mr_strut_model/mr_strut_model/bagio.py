"""ROS-free rosbag2 I/O for the strut rig: read any rosbag2 bag, write crash-tolerant bags.

This module is the one place callers import from; the work is split by job into

* :mod:`.bag_read` -- :func:`read_bag`: bag directories (``metadata.yaml``, versions 1-9),
  storage-file directories, ``.partial`` recordings and bare ``.mcap``/``.db3`` files;
  :class:`BagContents` with the topic table and lazy access to the messages,
* :mod:`.bag_storage` -- one storage file: rosbags' index, the fast MCAP chunk walker, torn MCAP
  files streamed, sqlite3 write-ahead logs merged; :mod:`.bag_typestore` -- the message types,
* :mod:`.cdr` -- the fast batch decoders into numpy (:class:`MultiArrayBatch`,
  :class:`FrameSeries`, ...) and the frame encoder,
* :mod:`.bag_write` -- :class:`BagWriter` (metadata version 9, MCAP, zstd chunks, atomic
  finish by rename) on :mod:`.mcap_write`'s chunk-flushing MCAP writer,
* :mod:`.bag_recover` -- :func:`recover_bag` for an interrupted recording,
* :mod:`.bag_common` -- :class:`BagError`, names, QoS presets, :class:`TopicInfo`.

None of them imports rclpy.
"""

from __future__ import annotations

from .bag_common import (
    FLOAT64,
    FLOAT64_MULTIARRAY,
    FLUID_PRESSURE,
    JOINT_STATE,
    METADATA_FILE,
    PARTIAL_SUFFIX,
    RECORDING_FILE,
    RECOVERING_SUFFIX,
    STORAGE_SUFFIXES,
    SUPPORTED_VERSIONS,
    WORK_SUFFIXES,
    BagError,
    BagMessage,
    QosSpec,
    TopicInfo,
    qos_profiles,
    qos_summary,
)
from .bag_read import BagContents, read_bag
from .bag_recover import recover_bag
from .bag_write import BagWriter, preload_writer
from .cdr import (
    Float64Batch,
    FluidPressureBatch,
    FrameSeries,
    JointStateBatch,
    MultiArrayBatch,
    decode_float64,
    decode_float64_multiarray,
    decode_fluid_pressure,
    decode_joint_state,
    encode_float64_multiarray,
    frame_series,
)

__all__ = [
    "FLOAT64", "FLOAT64_MULTIARRAY", "FLUID_PRESSURE", "JOINT_STATE", "METADATA_FILE", "PARTIAL_SUFFIX",
    "RECORDING_FILE", "RECOVERING_SUFFIX", "STORAGE_SUFFIXES", "SUPPORTED_VERSIONS", "WORK_SUFFIXES",
    "BagContents", "BagError", "BagMessage", "BagWriter", "Float64Batch", "FluidPressureBatch", "FrameSeries",
    "JointStateBatch", "MultiArrayBatch", "QosSpec", "TopicInfo", "decode_float64", "decode_float64_multiarray",
    "decode_fluid_pressure", "decode_joint_state", "encode_float64_multiarray", "frame_series",
    "preload_writer", "qos_profiles", "qos_summary", "read_bag", "recover_bag",
]
