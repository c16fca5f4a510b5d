"""The numpy protobuf encoders of the MCAP writer against protobuf's own classes."""

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from mjtrack.record.schemas import SCHEMAS
from mjtrack.record.wire import FrameTransformsEncoder, MessageEncoder, varints


def _varint_ref(v: int) -> bytes:
    out = bytearray()
    while True:
        b, v = v & 0x7F, v >> 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


def test_varints_equal_the_textbook_encoding(rng):
    v = np.concatenate([[0, 1, 127, 128, 16383, 16384, 2**32 - 1, 2**63], rng.integers(0, 2**40, 200)]).astype(
        np.uint64
    )
    assert varints(v) == b"".join(_varint_ref(int(x)) for x in v)
    assert varints(np.array([], np.uint64)) == b""
    # the short paths: all below 128 (one byte each), and few values (one at a time)
    for w in (v[:1], v[:3], v[:8], v[:24], v[:25], np.array([0, 1, 127]), np.ones(300, bool), rng.integers(0, 128, 50)):
        assert varints(w) == b"".join(_varint_ref(int(x)) for x in np.asarray(w).astype(np.uint64))
    # the narrow (uint32) path: link ends and counts (two groups), and up to 2^32 - 1 (five)
    for top in (2**14, 2**21, 2**32):
        w = np.concatenate([[0, 127, 128, top - 1], rng.integers(0, top, 500)])
        assert varints(w) == b"".join(_varint_ref(int(x)) for x in w)


@pytest.mark.parametrize("group", sorted(SCHEMAS))
@pytest.mark.parametrize("n", [0, 1, 5, 300])
def test_message_encoder_equals_protobuf(rng, group, n):
    cls = SCHEMAS[group]
    values, kwargs = {}, {}
    for f in cls.DESCRIPTOR.fields:
        size = n * (16 if f.name == "cov" else 1)
        if f.type == f.TYPE_DOUBLE:
            v = rng.normal(0, 1e3, size) if f.is_repeated else rng.normal()
            if f.is_repeated and size:
                v[0] = 0.0  # zeros (which proto3 leaves out of singular fields) and extremes
                v[-1] = -1e300
        elif f.type == f.TYPE_BOOL:
            v = rng.uniform(size=size) < 0.5 if f.is_repeated else bool(rng.uniform() < 0.5)
        else:
            v = rng.integers(0, 5000, size) if f.is_repeated else int(rng.integers(0, 5000))
        values[f.name] = v
        kwargs[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
    data = MessageEncoder(cls.DESCRIPTOR).encode(values)
    assert cls.FromString(data) == cls(**kwargs)


@pytest.mark.parametrize("group", sorted(SCHEMAS))
@pytest.mark.parametrize("n", [0, 1, 4, 300])
@pytest.mark.parametrize("top", [0x80, 5000])  # varints of one byte each (one matrix for all ticks), and longer
def test_encode_ticks_by_rows_equals_one_message_at_a_time(rng, group, n, top):
    """The per-field pass over K ticks (no offsets) gives each tick the bytes of encode()."""
    cls = SCHEMAS[group]
    enc = MessageEncoder(cls.DESCRIPTOR)
    K = 7
    t = np.arange(K) * 0.1
    cols = {}
    for f in cls.DESCRIPTOR.fields:
        if f.name == "t":
            continue
        shape = (K, n, 16) if f.name == "cov" else (K, n) if f.is_repeated else (K,)
        if f.type == f.TYPE_DOUBLE:
            cols[f.name] = rng.normal(0, 1e3, shape)
        elif f.type == f.TYPE_BOOL:
            cols[f.name] = rng.uniform(size=shape) < 0.5
        else:
            cols[f.name] = rng.integers(0, top, shape)
    got = enc.encode_ticks(t, cols, None)
    want = [
        enc.encode({**{k: (c[i].ravel() if c.ndim > 1 else c[i]) for k, c in cols.items()}, "t": t[i]})
        for i in range(K)
    ]
    assert got == want
    assert enc.encode_ticks(t[:0], {k: c[:0] for k, c in cols.items()}, None) == []


def test_message_encoder_singular_zero_and_nan_round_trip():
    cls = SCHEMAS["team"]
    msg = cls.FromString(MessageEncoder(cls.DESCRIPTOR).encode({"t": 0.0, "mean_error": float("nan"), "n_links": 0}))
    assert msg.t == 0.0 and np.isnan(msg.mean_error) and msg.n_links == 0


@pytest.mark.parametrize("n", [1, 4, 130])
def test_frame_transforms_encoder_equals_protobuf(rng, n):
    names = [f"uav{k}" for k in range(n)] + ["target"]
    enc = FrameTransformsEncoder(names)
    for t_ns in (0, 123_456_789, 5 * 10**9 + 7, 3600 * 10**9):  # the timestamp's varints change length
        xyz = rng.normal(0, 1e3, (n + 1, 3))
        xyz[0] = 0.0
        quat = np.zeros((n + 1, 4))
        quat[:, 2], quat[:, 3] = np.sin(0.3 * np.arange(n + 1)), np.cos(0.3 * np.arange(n + 1))
        ref = FrameTransforms()
        for k, name in enumerate(names):
            tf = FrameTransform(
                parent_frame_id="world",
                child_frame_id=name,
                translation=Vector3(x=xyz[k, 0], y=xyz[k, 1], z=xyz[k, 2]),
                rotation=Quaternion(x=quat[k, 0], y=quat[k, 1], z=quat[k, 2], w=quat[k, 3]),
            )
            tf.timestamp.seconds, tf.timestamp.nanos = divmod(t_ns, 1_000_000_000)
            ref.transforms.append(tf)
        assert FrameTransforms.FromString(enc.encode(t_ns, xyz, quat)) == ref


@pytest.mark.parametrize("n", [1, 4, 130])
def test_frame_transforms_of_a_batch_equal_one_tick_at_a_time(rng, n):
    """encode_ticks (a batch's ticks as byte matrices, grouped by the timestamp's
    length) gives each tick's encode() bytes exactly."""
    enc = FrameTransformsEncoder([f"uav{k}" for k in range(n)] + ["target"])
    t_ns = [0, 100_000_000, 123_456_789, 5 * 10**9 + 7, 127 * 10**9, 128 * 10**9 + 1, 3600 * 10**9]
    xyz = rng.normal(0, 1e3, (len(t_ns), n + 1, 3))
    quat = rng.normal(0, 1, (len(t_ns), n + 1, 4))
    got = enc.encode_ticks(t_ns, xyz, quat)
    assert got == [enc.encode(t, xyz[k], quat[k]) for k, t in enumerate(t_ns)]


@pytest.mark.parametrize("p", [0, 1, 2, 301])
def test_point3s_equal_protobuf_line_points(rng, p):
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive

    from mjtrack.record.wire import length_delimited, point3s

    xyz = rng.normal(0, 1e3, (p, 3))
    if p:
        xyz[0] = 0.0  # zeros, which protobuf leaves out
    fixed = LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=1.5, scale_invariant=True)
    got = LinePrimitive.FromString(fixed.SerializeToString() + point3s(5, xyz))
    want = LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=1.5, scale_invariant=True)
    for x, y, z in xyz.tolist():
        want.points.add(x=x, y=y, z=z)
    assert got == want
    # as a sub-message: field 11 of a SceneEntity
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

    ent = SceneEntity.FromString(
        SceneEntity(id="links").SerializeToString() + length_delimited(11, got.SerializeToString())
    )
    assert ent.id == "links" and ent.lines[0] == want


def test_double_slots_fill_a_template_like_protobuf(rng):
    """A SceneEntity serialised with sentinels, filled from an array, parses as the
    entity built with those numbers (zeros included); a sentinel seen twice is refused."""
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive

    from mjtrack.record.wire import DoubleSlots

    def entity(x):
        return SceneEntity(
            id="e",
            spheres=[
                SpherePrimitive(
                    pose=Pose(position=Vector3(x=x[i, 0], y=x[i, 1], z=1.0), orientation=Quaternion(w=x[i, 2]))
                )
                for i in range(x.shape[0])
            ],
        )

    S = DoubleSlots.sentinels(9).reshape(3, 3)
    slots = DoubleSlots(entity(S).SerializeToString(), S.ravel())
    vals = rng.normal(0, 100, (5, 3, 3))
    vals[0] = 0.0
    for got, v in zip(slots.fill(vals.reshape(5, -1)), vals):
        assert SceneEntity.FromString(got) == entity(v)
    with pytest.raises(ValueError, match="exactly once"):
        DoubleSlots(entity(np.full((3, 3), S[0, 0])).SerializeToString(), S.ravel())
