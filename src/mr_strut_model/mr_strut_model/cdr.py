"""Fast CDR decoding of the project's topics into numpy arrays, and the frame encoder.

Each payload's layout is validated against a template parsed from the first payload of its
length (counts, strings and alignment must match byte for byte); matching payloads are then
decoded together by slicing the stacked bytes, so a 60 s, 10 kHz campaign bag loads in about a
second.  With a ``typestore`` the first message of every template is cross-checked against
rosbags' deserializer.  Frames on ``daq/frames`` / ``model/frames`` keep the raw
Float64MultiArray layout (:class:`MultiArrayBatch`); :func:`frame_series` applies :mod:`.frames`
to label the channels.  Only plain CDR (XCDR1, ROS 2's encoding) is understood.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import frames as frames_layout
from .bag_common import FLOAT64, FLOAT64_MULTIARRAY, FLUID_PRESSURE, JOINT_STATE, NS_PER_S, BagError, one_line

# Templates tried per payload length before the remaining messages are parsed one at a time.
_MAX_TEMPLATES = 16


class _Cursor:
    """Walks one plain-CDR (XCDR1) payload: alignment is relative to the end of the 4-byte
    encapsulation header.  Records which byte ranges carry structure (counts, strings), which
    must be identical in every message sharing the template, and where the values live."""

    __slots__ = ("buf", "pos", "order", "struct", "fields", "where")

    def __init__(self, buf: bytes, where: str) -> None:
        if len(buf) < 4 or buf[0] != 0 or buf[1] not in (0, 1):
            raise BagError(f"{where}: not a plain CDR payload (header {bytes(buf[:4]).hex() or 'missing'})")
        self.buf = buf
        self.pos = 4
        self.order = "<" if buf[1] == 1 else ">"
        self.struct: list[tuple[int, int]] = [(0, 2)]
        self.fields: dict[str, tuple[int, int, str]] = {}
        self.where = where

    def _take(self, size: int, align: int) -> int:
        if size == 0:  # an empty sequence's elements are not aligned (Fast CDR, rosbags)
            return self.pos
        self.pos += (-(self.pos - 4)) % align
        start = self.pos
        if start + size > len(self.buf):
            raise BagError(f"{self.where}: CDR payload truncated at byte {start} of {len(self.buf)}")
        self.pos = start + size
        return start

    def u32(self) -> int:
        off = self._take(4, 4)
        self.struct.append((off, off + 4))
        return int(struct.unpack_from(self.order + "I", self.buf, off)[0])

    def string(self) -> str:
        n = self.u32()
        if n == 0:  # tolerated: some writers emit a zero length for ""
            return ""
        off = self._take(n, 1)
        raw = bytes(self.buf[off:off + n])
        if raw[-1:] != b"\x00":
            raise BagError(f"{self.where}: CDR string at byte {off} is not NUL-terminated")
        self.struct.append((off, off + n))
        return raw[:-1].decode("utf-8", "replace")

    def value(self, name: str, code: str, count: int = 1) -> None:
        size = struct.calcsize(code)
        off = self._take(size * count, size)
        self.fields[name] = (off, count, self.order + code)

    def f64_seq(self, name: str) -> int:
        n = self.u32()
        if n > (len(self.buf) - self.pos) // 8 + 1:
            raise BagError(f"{self.where}: sequence length {n} exceeds the payload")
        self.value(name, "d", n)
        return n

    def header(self) -> str:
        self.value("stamp_sec", "i")
        self.value("stamp_nanosec", "I")
        return self.string()

    def finish(self) -> None:
        if len(self.buf) - self.pos >= 4:  # up to 3 bytes of end padding, as rosbags accepts
            raise BagError(f"{self.where}: {len(self.buf) - self.pos} unexpected bytes after the message")


def _parse_multiarray(c: _Cursor) -> Any:
    ndim = c.u32()
    if ndim > len(c.buf):
        raise BagError(f"{c.where}: layout claims {ndim} dims")
    dims = tuple((c.string(), c.u32(), c.u32()) for _ in range(ndim))
    data_offset = c.u32()
    n = c.f64_seq("data")
    return dims, data_offset, n


def _parse_joint_state(c: _Cursor) -> Any:
    c.header()
    n_names = c.u32()
    if n_names > len(c.buf):
        raise BagError(f"{c.where}: JointState claims {n_names} names")
    names = tuple(c.string() for _ in range(n_names))
    return names, c.f64_seq("position"), c.f64_seq("velocity"), c.f64_seq("effort")


def _parse_fluid_pressure(c: _Cursor) -> Any:
    c.header()
    c.value("fluid_pressure", "d")
    c.value("variance", "d")
    return ()


def _parse_float64(c: _Cursor) -> Any:
    c.value("data", "d")
    return ()


def _decode_batch(payloads: Sequence[bytes], parse: Callable[[_Cursor], Any], where: str
                  ) -> tuple[Any, dict[str, np.ndarray], list[int]]:
    """Decode many payloads of one type: returns (signature, field -> (n, count) array, indices
    of the first message of each template).

    Messages are grouped by length; within a group the first unassigned payload is parsed into
    a template (signature, value fields, structural byte ranges) and every payload whose
    structural bytes equal the template's is decoded by slicing the stacked bytes with numpy.
    All payloads must share one signature (e.g. the same array layout); a change raises.
    """
    n = len(payloads)
    lengths = np.fromiter((len(x) for x in payloads), dtype=np.int64, count=n)
    out: dict[str, np.ndarray] = {}
    signature: Any = None
    first_of_template: list[int] = []
    uniform = n > 0 and bool((lengths == lengths[0]).all())
    for length in np.unique(lengths):
        idx = np.arange(n) if uniform else np.flatnonzero(lengths == length)
        joined = b"".join(payloads if uniform else [payloads[i] for i in idx])
        block = np.frombuffer(joined, dtype=np.uint8).reshape(idx.size, int(length))
        remaining = np.arange(idx.size)
        templates = 0
        while remaining.size:
            r0 = int(remaining[0])
            cur = _Cursor(block[r0].tobytes(), f"{where} message {int(idx[r0])}")
            sig = parse(cur)
            cur.finish()
            if signature is None:
                signature = sig
                for name, (_, count, code) in cur.fields.items():
                    out[name] = np.empty((n, count), dtype=np.dtype(code).newbyteorder("="))
            elif sig != signature:
                raise BagError(f"{where}: message {int(idx[r0])} has a different layout ({_sig_text(sig)}) "
                               f"than message {first_of_template[0]} ({_sig_text(signature)})")
            first_of_template.append(int(idx[r0]))
            # all rows still unassigned: plain slices instead of fancy-index copies
            whole = remaining.size == idx.size
            view = block if whole else block[remaining]
            if templates < _MAX_TEMPLATES:
                ok = np.ones(remaining.size, dtype=bool)
                for a, b in _merged(cur.struct):
                    ok &= (view[:, a:b] == block[r0, a:b]).all(axis=1)
            else:
                ok = np.zeros(remaining.size, dtype=bool)
                ok[0] = True
            templates += 1
            everything = bool(ok.all())
            sub = view if everything else view[ok]
            target = idx[remaining] if not everything else (idx if whole else idx[remaining])
            for name, (off, count, code) in cur.fields.items():
                size = np.dtype(code).itemsize
                vals = np.ascontiguousarray(sub[:, off:off + size * count]).view(code)
                out[name][target if everything else idx[remaining[ok]]] = vals.reshape(sub.shape[0], count)
            remaining = remaining[~ok]
    return signature, out, sorted(first_of_template)


def _merged(ranges: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    """Sorted byte ranges with touching neighbours joined (fewer numpy comparisons)."""
    out: list[tuple[int, int]] = []
    for a, b in sorted(ranges):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(b, out[-1][1]))
        else:
            out.append((a, b))
    return out


def _reference(typestore: Any, payload: bytes, msgtype: str, where: str, index: int) -> Any:
    """rosbags' reading of one payload, for the cross-check of the fast decoders."""
    try:
        return typestore.deserialize_cdr(payload, msgtype)
    except Exception as exc:  # noqa: BLE001 - SerdeError and friends
        raise BagError(f"{where}: message {index}: rosbags cannot deserialize it: {one_line(exc)}") from None


def _sig_text(sig: Any) -> str:
    text = repr(sig)
    return text if len(text) <= 120 else text[:117] + "..."


def _same(a: Any, b: Any) -> bool:
    return bool(np.array_equal(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64),
                               equal_nan=True))


def _stamps_ns(sec: np.ndarray, nanosec: np.ndarray) -> np.ndarray:
    return sec.astype(np.int64).reshape(-1) * NS_PER_S + nanosec.astype(np.int64).reshape(-1)


def _receive_times(timestamps_ns: np.ndarray | Sequence[int] | None, n: int) -> np.ndarray:
    if timestamps_ns is None:
        return np.zeros(n, dtype=np.int64)
    ts = np.asarray(timestamps_ns, dtype=np.int64)
    if ts.shape != (n,):
        raise BagError(f"{n} payloads but {ts.size} timestamps")
    return ts


@dataclass(frozen=True)
class MultiArrayBatch:
    """Float64MultiArray messages of one topic with a common layout.

    ``data[i]`` is message i's flat data [SI units of its channels]; ``dims`` are the layout's
    (label, size, stride) tuples.  :func:`frame_series` labels the channels of frames."""

    timestamps_ns: np.ndarray  # receive time per message [ns since epoch]
    dims: tuple[tuple[str, int, int], ...]
    data_offset: int
    data: np.ndarray  # (n_messages, n_values) float64

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def reshaped(self) -> np.ndarray:
        """``data`` as (n_messages, *dim sizes) when the layout is dense and starts at 0."""
        sizes = tuple(int(s) for _, s, _ in self.dims)
        if self.data_offset != 0 or int(np.prod(sizes)) != self.data.shape[1]:
            raise BagError(f"layout {self.dims} (offset {self.data_offset}) does not cover "
                           f"{self.data.shape[1]} values")
        return self.data.reshape((self.data.shape[0], *sizes))


@dataclass(frozen=True)
class FrameSeries:
    """Frames (blocks of N samples of C labelled channels) concatenated along time.

    ``data[c]`` is channel ``labels[c]`` over all samples of all frames, in message order."""

    timestamps_ns: np.ndarray  # receive time per frame [ns since epoch]
    labels: tuple[str, ...]
    samples_per_frame: int
    data: np.ndarray  # (C, n_frames * N) float64

    def __getitem__(self, label: str) -> np.ndarray:
        try:
            return self.data[self.labels.index(label)]
        except ValueError:
            raise BagError(f"frames have no channel '{label}' (have {', '.join(self.labels)})") from None

    @property
    def n_frames(self) -> int:
        """Number of frames (messages)."""
        return int(self.timestamps_ns.size)

    @property
    def n_samples(self) -> int:
        """Number of samples over all frames."""
        return int(self.data.shape[1])

    def sample_index_gaps(self) -> dict[str, int | None]:
        """Check the running ``sample_index``: missing samples (forward jumps), the number of
        jumps, and samples that repeat or go backwards; ``not_counts``: values that are no sample
        count at all (not finite, not whole, beyond 2^53: corrupt frames), left out of the rest."""
        if "sample_index" not in self.labels:
            raise BagError("frames carry no 'sample_index' channel")
        raw = np.asarray(self["sample_index"], dtype=float)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(raw) & (np.abs(raw) < 2.0**53) & (raw == np.rint(raw))
        idx = raw[ok].astype(np.int64)
        if idx.size == 0:
            return {"first_index": None, "last_index": None, "missing_samples": 0, "gaps": 0,
                    "repeated_or_backwards": 0, "not_counts": int(raw.size)}
        d = np.diff(idx)
        jumps = d[d > 1]
        return {"first_index": int(idx[0]), "last_index": int(idx[-1]),
                "missing_samples": int((jumps - 1).sum()), "gaps": int(jumps.size),
                "repeated_or_backwards": int((d <= 0).sum()), "not_counts": int(raw.size - idx.size)}


@dataclass(frozen=True)
class JointStateBatch:
    """sensor_msgs/JointState messages; arrays are (n_messages, n_joints).

    For the strut's prismatic joint the units are m, m/s and N (ROS convention: SI)."""

    timestamps_ns: np.ndarray  # receive time [ns since epoch]
    stamp_ns: np.ndarray  # header.stamp [ns since epoch]
    names: tuple[str, ...]
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    effort_n: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.size)

    def joint(self, name: str) -> dict[str, np.ndarray]:
        """One joint's columns (empty arrays for fields the publisher left empty)."""
        try:
            j = self.names.index(name)
        except ValueError:
            raise BagError(f"JointState has no joint '{name}' (has {', '.join(self.names)})") from None

        def col(a: np.ndarray) -> np.ndarray:
            return a[:, j] if a.shape[1] == len(self.names) else np.empty(0)

        return {"position_m": col(self.position_m), "velocity_m_s": col(self.velocity_m_s),
                "effort_n": col(self.effort_n)}


@dataclass(frozen=True)
class FluidPressureBatch:
    """sensor_msgs/FluidPressure messages (absolute pressure, as the message defines)."""

    timestamps_ns: np.ndarray
    stamp_ns: np.ndarray
    fluid_pressure_pa: np.ndarray
    variance_pa2: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.size)


@dataclass(frozen=True)
class Float64Batch:
    """std_msgs/Float64 messages (e.g. ``current/command`` [A])."""

    timestamps_ns: np.ndarray
    value: np.ndarray

    def __len__(self) -> int:
        return int(self.value.size)


def decode_float64_multiarray(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                              *, where: str = "Float64MultiArray", typestore: Any = None) -> MultiArrayBatch:
    """Decode std_msgs/Float64MultiArray CDR payloads with one layout into a 2-D array.

    With ``typestore`` the first message of every template is also deserialized by rosbags and
    compared (values and layout); a disagreement raises BagError.
    """
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        return MultiArrayBatch(ts, (), 0, np.empty((0, 0)))
    sig, out, firsts = _decode_batch(payloads, _parse_multiarray, where)
    dims, data_offset, _ = sig
    batch = MultiArrayBatch(ts, dims, int(data_offset), out["data"])
    if typestore is not None:
        for i in firsts:
            ref = _reference(typestore, payloads[i], FLOAT64_MULTIARRAY, where, i)
            ref_dims = tuple((d.label, int(d.size), int(d.stride)) for d in ref.layout.dim)
            if (ref_dims != dims or int(ref.layout.data_offset) != batch.data_offset
                    or not _same(ref.data, batch.data[i])):
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def decode_joint_state(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                       *, where: str = "JointState", typestore: Any = None) -> JointStateBatch:
    """Decode sensor_msgs/JointState CDR payloads (same joint names in every message)."""
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        e = np.empty((0, 0))
        return JointStateBatch(ts, np.empty(0, dtype=np.int64), (), e, e, e)
    sig, out, firsts = _decode_batch(payloads, _parse_joint_state, where)
    batch = JointStateBatch(ts, _stamps_ns(out["stamp_sec"], out["stamp_nanosec"]), sig[0],
                            out["position"], out["velocity"], out["effort"])
    if typestore is not None:
        for i in firsts:
            ref = _reference(typestore, payloads[i], JOINT_STATE, where, i)
            ok = (tuple(ref.name) == batch.names
                  and ref.header.stamp.sec * NS_PER_S + ref.header.stamp.nanosec == batch.stamp_ns[i]
                  and _same(ref.position, batch.position_m[i]) and _same(ref.velocity, batch.velocity_m_s[i])
                  and _same(ref.effort, batch.effort_n[i]))
            if not ok:
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def decode_fluid_pressure(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                          *, where: str = "FluidPressure", typestore: Any = None) -> FluidPressureBatch:
    """Decode sensor_msgs/FluidPressure CDR payloads."""
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        return FluidPressureBatch(ts, np.empty(0, dtype=np.int64), np.empty(0), np.empty(0))
    _, out, firsts = _decode_batch(payloads, _parse_fluid_pressure, where)
    batch = FluidPressureBatch(ts, _stamps_ns(out["stamp_sec"], out["stamp_nanosec"]),
                               out["fluid_pressure"][:, 0], out["variance"][:, 0])
    if typestore is not None:
        for i in firsts:
            ref = _reference(typestore, payloads[i], FLUID_PRESSURE, where, i)
            ok = (ref.header.stamp.sec * NS_PER_S + ref.header.stamp.nanosec == batch.stamp_ns[i]
                  and _same(ref.fluid_pressure, batch.fluid_pressure_pa[i])
                  and _same(ref.variance, batch.variance_pa2[i]))
            if not ok:
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def decode_float64(payloads: Sequence[bytes], timestamps_ns: Sequence[int] | np.ndarray | None = None,
                   *, where: str = "Float64", typestore: Any = None) -> Float64Batch:
    """Decode std_msgs/Float64 CDR payloads."""
    ts = _receive_times(timestamps_ns, len(payloads))
    if not payloads:
        return Float64Batch(ts, np.empty(0))
    _, out, firsts = _decode_batch(payloads, _parse_float64, where)
    batch = Float64Batch(ts, out["data"][:, 0])
    if typestore is not None:
        for i in firsts:
            if not _same(_reference(typestore, payloads[i], FLOAT64, where, i).data, batch.value[i]):
                raise BagError(f"{where}: message {i}: fast decoder disagrees with rosbags")
    return batch


def frame_series(batch: MultiArrayBatch, expected: Sequence[str] | None = None,
                 where: str = "frames") -> FrameSeries:
    """Label a :class:`MultiArrayBatch` of frames with :func:`.frames.unpack`'s layout rules."""
    if len(batch) == 0:
        return FrameSeries(batch.timestamps_ns, (), 0, np.empty((0, 0)))
    off = batch.data_offset  # values before the block (MultiArrayLayout.data_offset): skipped
    try:
        block = frames_layout.unpack([tuple(d) for d in batch.dims], batch.data[0, off:],
                                     tuple(expected) if expected else None, where=where)
    except frames_layout.FrameError as exc:
        raise BagError(str(exc)) from None
    c, n = block.data.shape
    vals = batch.data[:, off:]
    if block.sample_major:
        data = vals.reshape(len(batch), n, c).transpose(2, 0, 1).reshape(c, len(batch) * n)
    else:
        data = vals.reshape(len(batch), c, n).transpose(1, 0, 2).reshape(c, len(batch) * n)
    return FrameSeries(batch.timestamps_ns, block.labels, n, data)


def encode_float64_multiarray(dims: Sequence[tuple[str, int, int]], data: np.ndarray | Sequence[float],
                              data_offset: int = 0) -> bytes:
    """CDR (little endian) of a std_msgs/Float64MultiArray, e.g. from :func:`.frames.pack`.

    Equivalent to rosbags' serializer, but a few microseconds per frame."""
    parts = [b"\x00\x01\x00\x00", struct.pack("<I", len(dims))]
    pos = 4
    for label, size, stride in dims:
        raw = str(label).encode("utf-8") + b"\x00"
        pad = (-(pos + 4 + len(raw))) % 4
        parts.append(struct.pack("<I", len(raw)) + raw + b"\x00" * pad + struct.pack("<II", size, stride))
        pos += 4 + len(raw) + pad + 8
    arr = np.ascontiguousarray(data, dtype="<f8").reshape(-1)
    head = struct.pack("<II", int(data_offset), arr.size)
    pos += 8
    parts.append(head + b"\x00" * ((-pos) % 8 if arr.size else 0))
    parts.append(arr.tobytes())
    return b"".join(parts)



#: message type -> its batch decoder (what BagContents.load_arrays can decode)
DECODERS: dict[str, Callable[..., Any]] = {
    FLOAT64_MULTIARRAY: decode_float64_multiarray, JOINT_STATE: decode_joint_state,
    FLUID_PRESSURE: decode_fluid_pressure, FLOAT64: decode_float64,
}

__all__ = [
    "DECODERS", "Float64Batch", "FluidPressureBatch", "FrameSeries", "JointStateBatch", "MultiArrayBatch",
    "decode_float64", "decode_float64_multiarray", "decode_fluid_pressure", "decode_joint_state",
    "encode_float64_multiarray", "frame_series",
]
