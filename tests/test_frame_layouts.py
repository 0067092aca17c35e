"""daq/frames blocks laid out the way another writer of self-describing blocks may lay them out:
read as this layout where they cannot be misread, refused in one line where they can."""

from __future__ import annotations

import numpy as np
import pytest

from mr_strut_model import frames
from mr_strut_model.bagio import FLOAT64_MULTIARRAY, BagWriter, encode_float64_multiarray
from mr_strut_model.workbench.diagnose import load_runs

LABELS = frames.DAQ_CHANNELS
C, N = len(LABELS), 10


def _block(k: int = 0) -> np.ndarray:
    """A (C, N) block of frame k: distinct values everywhere, physical where it matters."""
    s = k * N + np.arange(N)
    t = s * 1e-4
    v = 0.03 * np.cos(t * 30.0)
    # the fluid side above the gas side by a drop that rises with the velocity (Eq 6)
    blk = np.vstack([1.7e9 + t, s, 0.01 + 0.001 * np.sin(t * 30.0), v, np.full(N, 1.0),
                     np.full(N, 1.0), 2.0e6 + 10.0 * s + 3e7 * v, 1.5e6 + 5.0 * s, 3.0e3 + s, np.full(N, 0.01)])
    assert blk.shape == (C, N)
    return blk


def _variants(blk: np.ndarray) -> dict[str, tuple[list[tuple[str, int, int]], np.ndarray]]:
    names = ",".join(LABELS)
    return {
        "this layout": frames.pack(LABELS, blk),
        "no channels: prefix": ([(names, C, C * N), ("samples", N, N)], blk.ravel()),
        "spaces after commas, samples dim unlabelled": ([(", ".join(LABELS), C, C * N), ("", N, N)], blk.ravel()),
        "sample-major": ([("samples", N, N * C), ("channels:" + names, C, C)], blk.T.ravel()),
        "sample-major, bare labels": ([("sample", N, N * C), (names, C, C)], blk.T.ravel()),
    }


@pytest.mark.parametrize("name", list(_variants(_block())))
def test_other_layouts_unpack_to_the_same_block(name):
    blk = _block()
    dims, flat = _variants(blk)[name]
    got = frames.unpack(dims, flat, LABELS)
    assert got.labels == LABELS
    np.testing.assert_array_equal(got.data, blk)


def test_one_sample_per_message_as_a_single_channels_dim():
    blk = _block()[:, :1]
    got = frames.unpack([("channels:" + ",".join(LABELS), C, C)], blk.ravel(), LABELS)
    np.testing.assert_array_equal(got.data, blk)


@pytest.mark.parametrize("dims, needle", [
    ([("a,b", 2, 4), ("c,d", 2, 2)], "are not 'channels:...', 'samples'"),      # two label lists
    ([("samples", 2, 4), ("x", 2, 2)], "are not 'channels:...', 'samples'"),    # none
    ([("samples", 2, 4), ("a,b", 2, 1)], "inconsistent with 2 labels"),         # sample-major, bad stride
    ([("a,b", 2, 4)], "layout has 1 dim"),                                       # 1 dim, stride != size
])
def test_layouts_that_could_be_misread_are_refused(dims, needle):
    with pytest.raises(frames.FrameError) as exc:
        frames.unpack(dims, np.zeros(4), None, where="bag /strut/daq/frames")
    assert needle in str(exc.value) and "bag /strut/daq/frames" in str(exc.value) and "\n" not in str(exc.value)


def _bag(path, sample_major: bool, n_frames: int = 40, offset: int = 0) -> None:
    """Frames of _block; ``offset`` values of padding before each block (layout.data_offset)."""
    with BagWriter(path, {"test_kind": "sinusoid"}) as w:
        w.add_topic("/strut/daq/frames", FLOAT64_MULTIARRAY)
        for k in range(n_frames):
            blk = _block(k)
            name = "sample-major" if sample_major else "this layout"
            dims, flat = _variants(blk)[name]
            flat = np.concatenate([np.full(offset, -1.0e30), flat])
            w.write("/strut/daq/frames", 1_767_225_600_000_000_000 + k * 1_000_000,
                    encode_float64_multiarray(dims, flat, data_offset=offset))


@pytest.mark.parametrize("sample_major, offset", [(True, 0), (False, 3), (True, 2)])
def test_bags_of_other_layouts_give_the_same_run(tmp_path, sample_major, offset):
    _bag(tmp_path / "cm", sample_major=False)
    _bag(tmp_path / "other", sample_major=sample_major, offset=offset)
    (a,) = load_runs([str(tmp_path / "cm")], raw_displacement=True)
    (b,) = load_runs([str(tmp_path / "other")], raw_displacement=True)
    assert a.time_s.size == 40 * N
    for ch in ("time_s", "displacement_m", "velocity_m_s", "current_a", "p_fluid_pa", "p_gas_pa", "force_n"):
        np.testing.assert_array_equal(getattr(b, ch), getattr(a, ch), err_msg=ch)


def test_a_live_frame_with_a_data_offset_is_read_after_it():
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from mr_strut_model.observer_node import block_msg, msg_data, msg_dims

    blk = _block()
    msg = block_msg(LABELS, blk)
    padded = Float64MultiArray()
    padded.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride) for d in msg.layout.dim]
    padded.layout.data_offset = 2
    padded.data = [7.0, 7.0] + list(msg.data)
    got = frames.unpack(msg_dims(padded), msg_data(padded), LABELS)
    np.testing.assert_array_equal(got.data, blk)
