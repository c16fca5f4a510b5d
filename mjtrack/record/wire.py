"""Protobuf wire encoding straight from numpy arrays, for the per-tick MCAP messages.

Filling protobuf objects costs a Python call per number (``tolist`` and a
repeated field's ``extend``, or an attribute per transform): at N = 1024
that was 22 ms a tick, twice the simulation's own tick. The numbers of a
tick already sit in numpy arrays, and protobuf's wire format for them is
simple, so these encoders write the bytes directly (Google's protobuf
encoding guide, "Packed Repeated Fields"):

* a message is a sequence of (key, value) records, key = field number << 3 |
  wire type; doubles are wire type 1 (8 bytes, little-endian), varints wire
  type 0, and length-delimited values (packed repeated scalars, strings,
  sub-messages) wire type 2 with a varint length first;
* proto3 omits fields at their default (0), but a parser accepts them
  written out, and fields in any order: every field is always written, the
  fixed parts of a sub-message first.

What comes out parses (with the schemas the log embeds) to the same
messages as filling the protobuf classes would give; the tests check it
against those classes, field by field.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = [
    "DoubleSlots",
    "varint",
    "varints",
    "length_delimited",
    "point3s",
    "MessageEncoder",
    "FrameTransformsEncoder",
]

_DOUBLE, _VARINT, _LEN = 1, 0, 2
_F8 = np.dtype("<f8")
_SMALL = 24  # up to this many values, plain Python beats numpy's per-call overhead (measured: N = 4)
_pack_double = struct.Struct("<d").pack
_ONE_BYTE = [bytes((i,)) for i in range(0x80)]


def varints(v: np.ndarray) -> bytes:
    """Concatenated base-128 varints of non-negative integers v (any shape):
    each value's 7-bit groups, low first, all but its last with the high bit
    set; as a (values, groups) byte matrix masked to each value's length."""
    v = np.asarray(v).astype(np.uint64, copy=False).ravel()
    if not v.size:
        return b""
    top = int(v.max())
    if top < 0x80:  # one byte each (flags, small counts)
        return v.astype(np.uint8).tobytes()
    if v.size <= _SMALL:  # (numpy's per-call overhead dominates: one varint at a time)
        return b"".join([varint(x) for x in v.tolist()])
    m = max(1, (top.bit_length() + 6) // 7)  # groups of the largest value
    # Group by group over all values, in the narrowest integer type that
    # holds them (link ends and counts are below 2^14: two groups, uint32):
    # out[:, g] is group g with the continuation bit, keep[:, g] whether the
    # value has a group g (it has one if its group g - 1 had more to come).
    rest: np.ndarray = v.astype(np.uint32) if top < 1 << 32 else v
    out = np.empty((v.size, m), np.uint8)
    keep = np.empty((v.size, m), bool)
    keep[:, 0] = True
    for g in range(m - 1):
        nxt = rest >> 7
        more = nxt != 0
        out[:, g] = (rest & 0x7F) | (more.view(np.uint8) << 7)
        keep[:, g + 1] = more
        rest = nxt
    out[:, m - 1] = rest  # (below 0x80: the largest value's last group)
    return out[keep].tobytes()


def varint(v: int) -> bytes:
    """The base-128 varint of one non-negative integer."""
    if v < 0x80:
        return _ONE_BYTE[v]
    out = bytearray()
    while v > 0x7F:
        out.append(v & 0x7F | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _key(number: int, wire: int) -> bytes:
    return varint(number << 3 | wire)


_len = varint


def length_delimited(number: int, data: bytes) -> bytes:
    """Field ``number`` holding ``data`` (a sub-message's bytes, or a packed run)."""
    return _key(number, _LEN) + _len(len(data)) + data


def point3s(number: int, xyz: np.ndarray) -> bytes:
    """Repeated ``foxglove.Point3`` field ``number`` (a sub-message a point: x
    1, y 2, z 3, doubles) for the points xyz (P, 3), as one byte matrix of
    fixed-width records."""
    xyz = np.ascontiguousarray(xyz, _F8).reshape(-1, 3)
    head = np.frombuffer(_key(number, _LEN) + _len(27), np.uint8)
    rec = np.empty((xyz.shape[0], head.size + 27), np.uint8)
    rec[:, : head.size] = head
    nums = xyz.view(np.uint8).reshape(-1, 3, 8)
    for c, key in enumerate((0x09, 0x11, 0x19)):
        at = head.size + 9 * c
        rec[:, at] = key
        rec[:, at + 1 : at + 9] = nums[:, c]
    return rec.tobytes()


class MessageEncoder:
    """Encodes one flat message type (scalars and repeated scalars only, the
    ``mjtrack.*`` schemas of :mod:`.schemas`) from numpy columns.

    descriptor: the message's protobuf descriptor (its fields' numbers,
    types and labels are read from it).
    """

    def __init__(self, descriptor):
        from google.protobuf.descriptor import FieldDescriptor as FD

        self.fields = []  # (name, key, kind, repeated)
        for f in descriptor.fields:
            if f.type == FD.TYPE_DOUBLE:
                kind = "f8"
            elif f.type in (FD.TYPE_UINT32, FD.TYPE_UINT64, FD.TYPE_BOOL):
                kind = "varint"
            else:
                raise TypeError(f"{descriptor.full_name}.{f.name}: type {f.type} is not a flat scalar")
            repeated = bool(f.is_repeated)
            wire = _LEN if repeated else (_DOUBLE if kind == "f8" else _VARINT)
            self.fields.append((f.name, _key(f.number, wire), kind, repeated))

    def encode(self, values: Mapping[str, np.ndarray | float | int]) -> bytes:
        """One message: ``values`` maps field names to a scalar or a 1-D array
        (repeated fields); a field that is absent is left out (its default)."""
        parts: list[bytes] = []
        for name, key, kind, repeated in self.fields:
            if name not in values:
                continue
            v = values[name]
            if repeated:  # (packed: proto3's default, and what the schemas declare)
                a = np.asarray(v)
                if not a.size:
                    continue
                data = a.astype(_F8, copy=False).tobytes() if kind == "f8" else varints(a)
                parts += (key, _len(len(data)), data)
            elif kind == "f8":
                parts += (key, _pack_double(float(v)))
            else:
                parts += (key, varint(int(v)))
        return b"".join(parts)

    def encode_ticks(self, t: np.ndarray, columns: Mapping[str, np.ndarray], offsets: np.ndarray | None) -> list[bytes]:
        """K messages, one per tick: field ``t`` from t (K,), every other from
        ``columns``: (K, ...) arrays taken row by row, or, with ``offsets``
        (K + 1,), concatenated per-tick runs (tick k's in [offsets[k],
        offsets[k + 1]))."""
        if offsets is None:
            return self._encode_rows(t, columns)
        out = []
        for k in range(t.size):
            lo, hi = int(offsets[k]), int(offsets[k + 1])
            vals = {name: col[lo:hi] for name, col in columns.items()}
            vals["t"] = t[k]
            out.append(self.encode(vals))
        return out

    def _encode_rows(self, t: np.ndarray, columns: Mapping[str, np.ndarray]) -> list[bytes]:
        """:meth:`encode_ticks` without offsets, a field at a time over all K
        ticks (the same bytes as :meth:`encode` of each row): doubles and
        packed doubles have a fixed width, so a field's K records are one
        byte matrix; varints go one by one."""
        K = t.size
        if not K:
            return []
        cols = {**columns, "t": t}
        per_field: list[list[bytes]] = []
        for name, key, kind, repeated in self.fields:
            if name not in cols:
                continue
            col = np.asarray(cols[name])
            if repeated:
                rows = col.reshape(K, -1)
                if not rows.shape[1]:
                    continue
                if kind == "f8":
                    per_field.append(_packed_rows(key, rows.astype(_F8).view(np.uint8)))
                elif rows.dtype == bool or (rows.dtype.kind in "iu" and rows.min() >= 0 and rows.max() < 0x80):
                    per_field.append(_packed_rows(key, rows.astype(np.uint8)))  # (a varint of one byte a value)
                else:
                    data = [varints(r) for r in rows]
                    per_field.append([key + _len(len(d)) + d for d in data])
            elif kind == "f8":
                buf = col.astype(_F8).tobytes()
                per_field.append([key + buf[8 * k : 8 * k + 8] for k in range(K)])
            else:
                per_field.append([key + varint(int(x)) for x in col.ravel().tolist()])
        return [b"".join(p) for p in zip(*per_field)] if per_field else [b""] * K


def _packed_rows(key: bytes, data: np.ndarray) -> list[bytes]:
    """A packed field ``key`` per row of ``data`` (K, W) uint8, its values' bytes
    (fixed width: doubles, or varints of one byte each), as one byte matrix."""
    head = np.frombuffer(key + _len(data.shape[1]), np.uint8)
    mat = np.hstack([np.broadcast_to(head, (data.shape[0], head.size)), data])
    w, buf = mat.shape[1], mat.tobytes()
    return [buf[k * w : (k + 1) * w] for k in range(data.shape[0])]


class DoubleSlots:
    """A message's bytes with some of its double fields left as slots, filled from arrays.

    ``data`` is the message serialised with the distinct values
    :meth:`sentinels` in its changing double fields (each must occur once in
    the bytes); a double is always 8 bytes on the wire, so the slots sit at
    fixed offsets and :meth:`fill` writes K messages' numbers as one byte
    matrix. (A slot that holds 0.0 is then written explicitly, which proto3
    readers accept; the template's other fields are as serialised.)
    """

    @staticmethod
    def sentinels(count: int) -> np.ndarray:
        """``count`` distinct doubles that no scene number takes (about 1e299)."""
        out: np.ndarray = 1.0e299 * (1.0 + np.arange(1, count + 1) * 2.0**-20)
        return out

    def __init__(self, data: bytes, sentinels: np.ndarray):
        # One pass over the template, not a bytes.find per sentinel (that was
        # O(S x len): 1.3 s at N = 1024, 8192 slots in 300 kB): every 8-byte
        # window read as a double, the windows that equal a sentinel kept.
        s = np.asarray(sentinels, _F8).ravel()
        buf = np.frombuffer(data, np.uint8)
        if buf.size < 8:
            raise ValueError("each sentinel must occur exactly once in the template")
        windows = np.lib.stride_tricks.sliding_window_view(buf, 8)  # (len - 7, 8), a view
        # (the sentinels share their top two bytes, the exponent: a cheap first cut)
        top = s.view(np.uint8).reshape(-1, 8)[:, 6:]
        cand = np.flatnonzero(np.isin(windows[:, 7], top[:, 1]) & np.isin(windows[:, 6], top[:, 0]))
        vals = np.ascontiguousarray(windows[cand]).view(_F8).ravel()
        order = np.argsort(s)
        pos = np.minimum(np.searchsorted(s[order], vals), s.size - 1)
        hit = s[order][pos] == vals
        which, where = order[pos[hit]], cand[hit]  # sentinel index, offset of each match
        counts = np.bincount(which, minlength=s.size)
        if s.size and (counts != 1).any():
            raise ValueError("each sentinel must occur exactly once in the template")
        offsets = np.empty(s.size, np.int64)
        offsets[which] = where
        self.template = buf
        self.at = offsets[:, None] + np.arange(8)  # (S, 8) byte positions
        self.size = s.size

    def fill(self, values: np.ndarray) -> list[bytes]:
        """K messages from values (K, S), in the slots' order."""
        values = np.ascontiguousarray(values, _F8).reshape(-1, self.size)
        buf = np.broadcast_to(self.template, (values.shape[0], self.template.size)).copy()
        buf[:, self.at] = values.view(np.uint8).reshape(values.shape[0], self.size, 8)
        flat, w = buf.tobytes(), buf.shape[1]
        return [flat[r * w : (r + 1) * w] for r in range(values.shape[0])]


class FrameTransformsEncoder:
    """``foxglove.FrameTransforms`` with one transform per frame, built from
    arrays: each transform is its fixed bytes (parent and child frame ids),
    then the tick's timestamp, translation and rotation, written into one
    buffer with numpy.

    children: the child frame ids; parent: the parent frame's.
    """

    # FrameTransform: timestamp 1, parent_frame_id 2, child_frame_id 3, translation 4 (Vector3 x, y, z: 1-3),
    # rotation 5 (Quaternion x, y, z, w: 1-4); Timestamp: seconds 1, nanos 2; FrameTransforms: transforms 1.
    _VEC = 3 * 9  # three (key, double)
    _QUAT = 4 * 9

    def __init__(self, children: Sequence[str], parent: str = "world"):
        p = parent.encode()
        self._static = [b"\x12" + _len(len(p)) + p + b"\x1a" + _len(len(c.encode())) + c.encode() for c in children]
        self.n = len(children)
        geo = np.zeros((self.n, 2 + self._VEC + 2 + self._QUAT), np.uint8)  # translation then rotation, with keys
        geo[:, 0], geo[:, 1] = 0x22, self._VEC
        geo[:, 2 + self._VEC], geo[:, 3 + self._VEC] = 0x2A, self._QUAT
        for c, key in enumerate((0x09, 0x11, 0x19)):
            geo[:, 2 + 9 * c] = key
        for c, key in enumerate((0x09, 0x11, 0x19, 0x21)):
            geo[:, 4 + self._VEC + 9 * c] = key
        self._geo = geo
        self._layouts: dict[int, tuple[bytes, np.ndarray, np.ndarray]] = {}  # by the timestamp's length

    def _prepare(self, ts_len: int) -> tuple[bytes, np.ndarray, np.ndarray]:
        """The message with zeros where the numbers go, and where they go."""
        dyn = 2 + ts_len + self._geo.shape[1]  # (timestamp key and length, its bytes, the geometry)
        chunks: list[bytes] = []
        where: list[int] = []
        pos = 0
        for s in self._static:
            inner = len(s) + dyn
            head = b"\x0a" + _len(inner)
            chunks += (head, s, bytes(dyn))
            pos += len(head) + len(s)
            where.append(pos)
            pos += dyn
        template = b"".join(chunks)
        start = np.array(where, np.int64)
        ts_at = start[:, None] + np.arange(2 + ts_len)
        geo_at = start[:, None] + 2 + ts_len + np.arange(self._geo.shape[1])
        return template, ts_at, geo_at

    def encode_ticks(self, t_ns: Sequence[int], xyz: np.ndarray, quat: np.ndarray) -> list[bytes]:
        """K messages at once (the same bytes as :meth:`encode` of each tick):
        t_ns (K,) ns, xyz (K, n, 3), quat (K, n, 4). Ticks whose timestamps
        encode to the same length share a layout and are filled as one
        (K', message length) byte matrix."""
        nums = np.ascontiguousarray(np.concatenate([xyz, quat], axis=2), _F8)  # (K, n, 7)
        cols = np.array([3 + 9 * c for c in range(3)] + [5 + self._VEC + 9 * c for c in range(4)])
        geo = np.broadcast_to(self._geo, (len(t_ns), *self._geo.shape)).copy()  # (K, n, G)
        geo[:, :, cols[:, None] + np.arange(8)] = nums.view(np.uint8).reshape(len(t_ns), self.n, 7, 8)
        stamps = []
        for t in t_ns:
            sec, nanos = divmod(int(t), 1_000_000_000)
            ts = b"\x08" + varint(sec) + b"\x10" + varint(nanos)
            stamps.append(b"\x0a" + _len(len(ts)) + ts)
        out: list[bytes] = [b""] * len(stamps)
        for length in {len(x) for x in stamps}:
            ks = [k for k, x in enumerate(stamps) if len(x) == length]
            if length - 2 not in self._layouts:
                self._layouts[length - 2] = self._prepare(length - 2)
            template, ts_at, geo_at = self._layouts[length - 2]
            buf = np.broadcast_to(np.frombuffer(template, np.uint8), (len(ks), len(template))).copy()
            buf[:, ts_at] = np.frombuffer(b"".join(stamps[k] for k in ks), np.uint8).reshape(len(ks), 1, length)
            buf[:, geo_at] = geo[ks]
            flat, w = buf.tobytes(), buf.shape[1]
            for r, k in enumerate(ks):
                out[k] = flat[r * w : (r + 1) * w]
        return out

    def encode(self, t_ns: int, xyz: np.ndarray, quat: np.ndarray) -> bytes:
        """One message at time t_ns (ns) for the frames' translations xyz
        (n, 3) m and rotations quat (n, 4) as x, y, z, w."""
        sec, nanos = divmod(int(t_ns), 1_000_000_000)
        ts = b"\x08" + varint(sec) + b"\x10" + varint(nanos)
        if len(ts) not in self._layouts:
            self._layouts[len(ts)] = self._prepare(len(ts))
        template, ts_at, geo_at = self._layouts[len(ts)]
        buf = np.frombuffer(template, np.uint8).copy()
        buf[ts_at] = np.frombuffer(b"\x0a" + _len(len(ts)) + ts, np.uint8)
        geo = self._geo.copy()
        nums = np.ascontiguousarray(np.concatenate([xyz, quat], axis=1), _F8)  # (n, 7)
        cols = [3 + 9 * c for c in range(3)] + [5 + self._VEC + 9 * c for c in range(4)]
        for c, at in enumerate(cols):
            geo[:, at : at + 8] = nums[:, c : c + 1].view(np.uint8)
        buf[geo_at] = geo
        return buf.tobytes()
