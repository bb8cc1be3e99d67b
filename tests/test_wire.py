"""Tests for the wire format (fastslam.net.wire) and the core <-> message conversions
(fastslam.net.messages): round trips, every kind of bad input, and a property test that throws
more than 10,000 random messages at the decoder."""

from __future__ import annotations

import functools
import math
import re
import struct
from pathlib import Path

import hypothesis.extra.numpy as hnp
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fastslam.core.association import Association
from fastslam.core.config import ID_LIMIT, FilterConfig, MotionConfig, RobotModel, SensorConfig
from fastslam.core.frames import Frame
from fastslam.core.mapping import Candidates, KnownSlices, StepRecord
from fastslam.core.proposal import Proposal, Sample
from fastslam.net import wire
from fastslam.net.messages import (
    check_rows,
    frame_fields,
    frame_from,
    job_fields,
    record_fields,
    record_from,
    result_fields,
    slices_fields,
    slices_from,
    tracked_from,
)
from fastslam.net.wire import (
    MIB,
    NESTED,
    SCHEMAS,
    WIRE_VERSION,
    Arr,
    Message,
    Num,
    Str,
    WireError,
    decode,
    encode,
)

P, Z, C, M = 5, 3, 4, 6
ALL_KINDS = tuple(SCHEMAS)
NUMPY_DTYPE = {"<f8": np.dtype(np.float64), "<i8": np.dtype(np.int64), "|b1": np.dtype(bool)}
NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
RESERVED = {"workers", "services", "sites"}


# --- valid messages --------------------------------------------------------------------------


def _spd(rng: np.random.Generator, lead: tuple[int, ...], k: int) -> np.ndarray:
    """Symmetric positive definite matrices of shape `lead + (k, k)`."""
    a = rng.normal(size=(*lead, k, k))
    return a @ np.swapaxes(a, -1, -2) + k * np.eye(k)


ROBOT = RobotModel(
    MotionConfig("unicycle", 0.0, (0.1, 0.2), 0.5),
    SensorConfig(0.15, 0.02, 6.0, 2.0),
    (1.0, -2.0, 0.3),
)
FILTER = FilterConfig(
    particles=P,
    seed=7,
    association="unknown",
    resample_threshold=0.5,
    resampler="stratified",
    gate_accept=5.0,
    gate_new=20.0,
    candidate_margin_m=2.5,
)


def _known_slices(rng: np.random.Generator) -> dict:
    return {
        "map_seq": 3,
        "slots": np.tile([0, -1, 9], (P, 1)),
        "associated": np.tile([True, False, False], (P, 1)),
        "new": np.tile([False, False, True], (P, 1)),
        "mean": rng.normal(0.0, 10.0, (P, Z, 2)),
        "cov": _spd(rng, (P, Z), 2),
    }


def _candidates(rng: np.random.Generator) -> dict:
    slots = np.array([[0, 1, 3, -1], [0, 2, -1, -1], [-1] * 4, [1, 2, 3, 4], [0, -1, -1, -1]])
    return {
        "map_seq": 8,
        "slots": slots,
        "mean": rng.normal(0.0, 10.0, (P, C, 2)),
        "cov": _spd(rng, (P, C), 2),
        "count": np.array([4, 3, 0, 5, 2]),
    }


def _record(rng: np.random.Generator) -> dict:
    associated = np.tile([True, False, False], (P, 1))
    new = np.tile([False, False, True], (P, 1))
    return {
        "seq": 12,
        "prev_seq": 10,
        "z": np.column_stack([rng.uniform(0.5, 6.0, Z), rng.uniform(-1.0, 1.0, Z)]),
        "z_ids": np.array([4, -1, 9]),
        "poses": rng.normal(size=(P, 3)),
        "log_w": -rng.uniform(0.0, 5.0, P),
        "ancestors": np.array([0, 0, 2, 3, 3]),
        "slots": np.where(associated, 1, np.where(new, 4, -1)),
        "associated": associated,
        "new": new,
        "resample_after": False,
    }


def valid_fields(kind: str, nested: str = "known_slices", seed: int = 0) -> dict:
    """Realistic, valid fields of message `kind` (P=5 particles, Z=3 observations, C=4
    candidates, M=6 landmarks); a track_job nests `nested`."""
    rng = np.random.default_rng(seed)
    robot = wire.robot_fields(ROBOT)
    filt = wire.filter_fields(FILTER)
    prior = wire.prior_fields("world_map.json", "ab" * 32)
    if kind == "hello":
        return {
            "robot": "robot_1", "resume": True, "frame_rate_hz": 40.0, **robot, **prior,
            "site": "yard",
        }  # fmt: skip
    if kind == "welcome":
        return {
            "robot": "robot_1",
            "next_seq": 12,
            **filt,
            **wire.site_start_fields(("yard", 3, 40)),
        }
    if kind == "frame":
        return {
            "seq": 12,
            "t_s": 3.25,
            "dt_s": 0.1,
            "control": np.array([1.5, -0.2]),
            "z": np.array([[2.0, 0.1], [4.5, -0.7], [0.3, 1.2]]),
            "z_ids": np.array([4, -1, 9]),
            "sent_s": 1.7e9,
            "quiet": False,
        }
    if kind == "pose":
        return {
            "robot": "robot_1",
            "seq": 12,
            "t_s": 3.25,
            "mean": np.array([1.0, 2.0, -0.5]),
            "cov": _spd(rng, (), 3),
            "map_term": _spd(rng, (), 3),
            "particles": P,
            "map_seq": 11,
            "resampled": True,
            "tracker_s": 0.004,
            "workers_s": 0.002,
            "map_wait_s": 0.001,
        }
    if kind == "start":
        return {
            "robot": "robot_1", "resume": False, **robot, **filt, **prior, "site": "",
            "site_version": -1,
        }  # fmt: skip
    if kind == "poses":
        k = 4
        return {
            "robot": "robot_1",
            "seq": np.arange(20, 20 + k),
            "t_s": 0.5 + 0.025 * np.arange(k),
            "mean": rng.normal(size=(k, 3)),
            "cov": _spd(rng, (k,), 3),
            "map_term": _spd(rng, (k,), 3),
            "map_seq": np.array([-1, 19, 19, 22]),
            "resampled": np.array([False, True, False, False]),
            "tracker_s": rng.uniform(0, 0.01, k),
            "workers_s": rng.uniform(0, 0.01, k),
            "map_wait_s": rng.uniform(0, 0.01, k),
        }
    if kind == "started":
        return {"robot": "robot_1", "last_seq": 41, "site_version": 3, "site_landmarks": 40}
    if kind == "slice_request":
        return {
            "seq": 12,
            "min_seq": -1,
            "last_record": 8,
            "particles": P,
            "poses": rng.normal(size=(P, 3)),
            "z_ids": [4, -1, 9],
        }
    if kind == "known_slices":
        return _known_slices(rng)
    if kind == "candidates":
        return _candidates(rng)
    if kind == "track_job":
        slices = _known_slices(rng) if nested == "known_slices" else _candidates(rng)
        return {
            "robot": "robot_1",
            "seq": 12,
            "lo": 5,
            "hi": 10,
            **wire.motion_fields(ROBOT.motion),
            **wire.sensor_fields(ROBOT.sensor),
            "association": "known" if nested == "known_slices" else "unknown",
            "gate_accept": 5.0,
            "gate_new": 20.0,
            "candidate_margin_m": 2.5,
            "order": "resample_first",
            "seed": 7,
            "unmatched_nis": 0.0,
            "poses": rng.normal(size=(P, 3)),
            "pose_cov": _spd(rng, (P,), 3),
            "controls": np.array([[1.5, -0.2], [1.4, 0.1]]),
            "dt_s": np.array([0.025, 0.03]),
            "z": np.array([[2.0, 0.1], [4.5, -0.7], [0.3, 1.2]]),
            "slices": (nested, slices),
        }
    if kind == "held_job":
        rec = _record(rng)
        return {
            "robot": "robot_1",
            "epoch": "0f" * 16,
            "seq": 13,
            "lo": 2,
            "hi": P,
            "particles": P,
            **wire.motion_fields(ROBOT.motion),
            **wire.sensor_fields(ROBOT.sensor),
            **{k: wire.filter_value(FILTER, k) for k in wire.HELD_FILTER_FIELDS},
            "has_prior": True,
            "poses": np.zeros((0, 3)),
            "pose_cov": np.zeros((0, 3, 3)),
            "controls": np.array([[1.5, -0.2], [1.4, 0.1]]),
            "dt_s": np.array([0.025, 0.03]),
            "z": np.array([[2.0, 0.1], [4.5, -0.7], [0.3, 1.2]]),
            "z_ids": [4, -1, 9],
            "map_seq": 12,
            "base_seq": 10,
            "ancestors": np.array([0, 3, 3]),
            "parent_rows": np.array([0]),
            "parent_mean": rng.normal(size=(1, 3)),
            "parent_chol": np.linalg.cholesky(_spd(rng, (1,), 3)),
            "parent_sampled": np.zeros((0, 3)),
            "parent_slots": rec["slots"][:1],
            "parent_associated": rec["associated"][:1],
            "parent_new": rec["new"][:1],
        }
    if kind == "rows_request":
        return {"robot": "robot_1", "map_seq": 12, "rows": np.array([1, 3, 4]), "with_prior": True}
    if kind == "map_rows":
        box = np.array([[[0.5, -1.0], [2.5, 3.0]], [[np.inf, np.inf], [-np.inf, -np.inf]]])
        return {
            "robot": "robot_1",
            "map_seq": 12,
            "leaf_size": 4,
            "fanout": 16,
            "depth": 1,
            "root": np.array([1, -1, 0]),
            "count": np.array([3, 4, 0]),
            "level_sizes": np.array([2]),
            "nodes": np.tile(np.array([1] + [0] * 15), (2, 1)),
            "node_box": box,
            "leaf": rng.normal(size=(1, 4, 8)),
            "leaf_box": box[:1],
            "poses": rng.normal(size=(3, 3)),
            "log_w": -rng.uniform(0.0, 5.0, 3),
            "base_keys": np.array([(1 << 48) + 0]),
            "known": True,
            "ids": np.array([4, 9, 2, 7]),
            "prior_ids": np.array([2, 7]),
            "prior_mean": rng.normal(size=(2, 2)),
            "prior_cov": _spd(rng, (2,), 2),
        }
    if kind == "track_result":
        return {
            "robot": "robot_1",
            "seq": 12,
            "lo": 5,
            "hi": 10,
            "compute_s": 0.0125,
            "mean": rng.normal(size=(P, 3)),
            "chol": np.linalg.cholesky(_spd(rng, (P,), 3)),
            "sampled": np.zeros((0, 3)),
            "log_weight": -rng.uniform(0.0, 5.0, P),
            "slots": np.tile([0, -1, 2], (P, 1)),
            "associated": np.tile([True, False, False], (P, 1)),
            "new": np.tile([False, False, True], (P, 1)),
            "held_centre": rng.normal(0.0, 10.0, (Z, 2)),
            "held_spread": rng.uniform(0.0, 1.0, Z),
        }
    if kind == "record":
        return _record(rng)
    if kind == "map":
        return {
            "robot": "robot_1",
            "map_seq": 11,
            "association": "known",
            "total": 10,
            "start": 2,
            "ids": np.arange(2, 2 + M),
            "mean": rng.normal(0.0, 10.0, (M, 2)),
            "cov": _spd(rng, (M,), 2),
        }
    if kind == "site_merge":
        return {
            "robot": "robot_1",
            "site": "yard",
            "site_version": 3,
            "last_seq": 41,
            "poses": rng.normal(size=(7, 3)),
            "inherited_ids": np.array([2, 5, 9, 11]),
            "inherited": _spd(rng, (4,), 2),
        }
    if kind == "site_merged":
        return {
            "site": "yard", "from_version": 3, "version": 5, "landmarks": 44, "continued": 30,
            "matched": 0, "added": 4, "removed": 0,
        }  # fmt: skip
    if kind == "site_map":
        return {
            "site": "yard",
            "version": 5,
            "versions": np.arange(6),
            "association": "unknown",
            "next_id": 60,
            "total": 10,
            "start": 2,
            "ids": np.arange(2, 2 + M),
            "mean": rng.normal(0.0, 10.0, (M, 2)),
            "cov": _spd(rng, (M,), 2),
            "existence": rng.uniform(0.0, 3.0, M),
            "seen": np.arange(M),
        }
    if kind == "site_open":
        return {"robot": "robot1", "site": "yard", "association": "known", "site_version": -1}
    if kind == "site_run":
        return {
            "final": True,
            "robot": "robot1",
            "site": "yard",
            "site_version": 2,
            "last_seq": 40,
            "association": "unknown",
            "ids": np.arange(M),
            "mean": rng.normal(0.0, 10.0, (M, 2)),
            "cov": _spd(rng, (M,), 2),
            "origin": np.full(M, -1),
            "poses": rng.normal(0.0, 1.0, (7, 3)),
            "max_range_m": 20.0,
            "fov_rad": 3.0,
        }
    if kind == "ack":
        return {"ok": False, "detail": "refused: frame 3 repeated"}
    raise AssertionError(f"no valid fields for {kind!r}: add them")


# One valid message per (kind, nesting); track_job twice.
CASES = [(k, "known_slices") for k in ALL_KINDS] + [("track_job", "candidates")]
CASE_IDS = [k if k != "track_job" else f"track_job-{n}" for k, n in CASES]
ENCODED = {(k, n): encode(k, valid_fields(k, n)) for k, n in CASES}


def unpacked(kind: str = "frame", nested: str = "known_slices") -> dict:
    """A valid message as its msgpack map, to spoil."""
    return msgpack.unpackb(ENCODED[(kind, nested)], raw=False)


def pack(raw) -> bytes:
    return msgpack.packb(raw, use_bin_type=True)


def as_fields(msg: Message) -> dict:
    """A decoded message's fields in the form `encode` takes (nested as a (kind, fields))."""
    out = dict(msg.fields)
    for name, value in out.items():
        if isinstance(value, Message):
            out[name] = (value.kind, as_fields(value))
    return out


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def assert_matches(msg: Message, kind: str, fields: dict) -> None:
    """`msg` holds exactly `fields`: equal values, exact dtypes, shapes and scalar types."""
    schema = SCHEMAS[kind]
    assert isinstance(msg, Message)
    assert msg.kind == kind
    nested = NESTED.get(kind)
    assert set(msg.fields) == set(schema.fields) | ({nested[0]} if nested else set())
    for name, spec in schema.fields.items():
        got = msg[name]
        if isinstance(spec, Arr):
            want = np.asarray(fields[name], dtype=NUMPY_DTYPE[spec.dtype])
            assert isinstance(got, np.ndarray), name
            assert got.dtype == NUMPY_DTYPE[spec.dtype] and got.dtype.isnative, name
            assert got.shape == want.shape, name
            assert got.tobytes() == want.tobytes(), name  # bit for bit, -0.0 included
        elif isinstance(spec, Num):
            assert type(got) is spec.kind, name
            assert got == fields[name], name
            if spec.kind is float:
                assert _bits(got) == _bits(float(fields[name])), name
        else:
            assert type(got) is str and got == fields[name], name
    if nested:
        sub_kind, sub = fields[nested[0]]
        assert_matches(msg[nested[0]], sub_kind, sub)


def assert_same(a: Message, b: Message) -> None:
    assert_matches(b, a.kind, as_fields(a))


def assert_conforms(msg: Message, expected: tuple[str, ...], dims: dict | None = None) -> None:
    """An independent check that a decoded message satisfies its schema."""
    assert isinstance(msg, Message)
    assert msg.kind in expected
    dims = {} if dims is None else dims
    schema = SCHEMAS[msg.kind]
    nested = NESTED.get(msg.kind)
    assert set(msg.fields) == set(schema.fields) | ({nested[0]} if nested else set())
    arrays = []
    for name, spec in schema.fields.items():
        v = msg[name]
        if isinstance(spec, Arr):
            assert isinstance(v, np.ndarray) and v.dtype == NUMPY_DTYPE[spec.dtype], name
            assert v.ndim == len(spec.shape), name
            for dim, size in zip(spec.shape, v.shape, strict=True):
                if isinstance(dim, int):
                    assert size == dim, name
                else:
                    assert dims.setdefault(dim, size) == size, name
            if spec.dtype == "<f8":
                assert (~np.isnan(v) if spec.infinite else np.isfinite(v)).all(), name
            arrays.append((name, spec, v))
        elif isinstance(spec, Num):
            assert type(v) is spec.kind, name
            if spec.kind is float:
                assert math.isfinite(v), name
            if spec.kind is not bool:
                assert spec.lo is None or v >= spec.lo, name
                assert spec.hi is None or v <= spec.hi, name
        else:
            assert type(v) is str and len(v) <= spec.max_len, name
            assert spec.choices is None or v in spec.choices, name
            if spec.name and not (spec.empty and v == ""):
                # Only robot ids are kept from the reserved key chunks (keys.check_name).
                assert NAME_RE.fullmatch(v), name
                assert spec.what != "robot id" or v not in RESERVED, name
    for name, spec, v in arrays:  # bounds once every dimension is known
        if v.size and spec.lo is not None:
            assert v.min() >= spec.lo, name
        if v.size and spec.hi is not None:
            assert v.max() < (spec.hi if isinstance(spec.hi, int) else dims[spec.hi]), name
    if nested:
        assert_conforms(msg[nested[0]], nested[1], dims)


def check_decoder(data, expected: tuple[str, ...]) -> Message | None:
    """The property: decode returns a message that satisfies its schema and survives a
    re-encode unchanged, or raises WireError with a message; nothing else."""
    try:
        msg = decode(data, expected)
    except WireError as exc:
        assert str(exc)
        return None
    assert_conforms(msg, expected)
    assert_same(msg, decode(encode(msg.kind, as_fields(msg)), msg.kind))
    return msg


def rejects(raw, expected, match: str) -> str:
    """`raw` (bytes, or a map to pack) is refused with a WireError matching `match`."""
    data = raw if isinstance(raw, bytes | bytearray | memoryview) else pack(raw)
    with pytest.raises(WireError, match=match) as info:
        decode(data, expected)
    return str(info.value)


# --- round trips -----------------------------------------------------------------------------


def test_every_message_type_has_a_valid_case():
    assert {k for k, _ in CASES} == set(SCHEMAS)
    assert set(NESTED) == {"track_job"}
    # No two types share a field set, so a message relabelled with another type never passes.
    field_sets = [frozenset(s.fields) for s in SCHEMAS.values()]
    assert len(set(field_sets)) == len(field_sets)


@pytest.mark.parametrize(("kind", "nested"), CASES, ids=CASE_IDS)
def test_round_trip(kind, nested):
    fields = valid_fields(kind, nested)
    data = encode(kind, fields)
    assert isinstance(data, bytes)
    assert len(data) <= SCHEMAS[kind].max_bytes
    msg = decode(data, kind)
    assert_matches(msg, kind, fields)
    assert_conforms(msg, (kind,))
    # A receiver expecting several types gets the right one.
    assert decode(data, ALL_KINDS).kind == kind
    assert decode(bytearray(data), (kind,)).kind == kind
    assert decode(memoryview(data), kind).kind == kind


@pytest.mark.parametrize(("kind", "nested"), CASES, ids=CASE_IDS)
def test_wire_layout(kind, nested):
    """The documented layout: v, type, and arrays as {dtype, shape, data} little-endian C order."""
    fields = valid_fields(kind, nested)
    raw = unpacked(kind, nested)
    assert raw["v"] == WIRE_VERSION == 16
    assert raw["type"] == kind
    for name, spec in SCHEMAS[kind].fields.items():
        if isinstance(spec, Arr):
            arr = np.asarray(fields[name], dtype=NUMPY_DTYPE[spec.dtype])
            assert raw[name] == {
                "dtype": spec.dtype,
                "shape": list(arr.shape),
                "data": arr.astype(spec.dtype).tobytes(order="C"),
            }
    if kind in NESTED:
        assert raw["slices"]["type"] == nested and raw["slices"]["v"] == WIRE_VERSION


def test_encode_normalises_layout_and_byte_order():
    fields = valid_fields("record")
    fields["poses"] = np.asfortranarray(fields["poses"])  # not C order
    fields["log_w"] = fields["log_w"].astype(">f8")  # big-endian
    fields["z_ids"] = fields["z_ids"].astype(np.int32)
    fields["ancestors"] = [0, 0, 2, 3, 3]  # a list
    raw = msgpack.unpackb(encode("record", fields), raw=False)
    assert raw["poses"]["data"] == np.ascontiguousarray(fields["poses"]).astype("<f8").tobytes()
    assert raw["log_w"]["dtype"] == "<f8"
    assert raw["z_ids"]["dtype"] == "<i8"
    msg = decode(pack(raw), "record")
    assert_matches(msg, "record", fields)


def test_int_for_float_scalar_decodes_as_float():
    raw = unpacked("frame")
    raw["t_s"], raw["dt_s"] = 3, 0
    msg = decode(pack(raw), "frame")
    assert type(msg["t_s"]) is float and msg["t_s"] == 3.0
    assert type(msg["dt_s"]) is float and msg["dt_s"] == 0.0


def test_empty_dimensions_round_trip():
    fields = valid_fields("frame") | {"z": np.zeros((0, 2)), "z_ids": np.zeros(0, dtype=np.int64)}
    msg = decode(encode("frame", fields), "frame")
    assert msg["z"].shape == (0, 2) and msg["z_ids"].shape == (0,)
    assert frame_from(msg).z.shape == (0, 2)


def test_frame_conversion_round_trip():
    frame = Frame.make(41, 12.5, 0.25, [0.8, -0.1], [[3.0, 0.5], [0.0, -3.1]], [7, -1])
    msg = decode(encode("frame", frame_fields(frame, sent_s=99.5)), "frame")
    assert msg["sent_s"] == 99.5
    back = frame_from(msg)
    assert isinstance(back, Frame)
    assert (back.seq, back.t_s, back.dt_s) == (41, 12.5, 0.25)
    for name in ("control", "z", "z_ids"):
        got, want = getattr(back, name), getattr(frame, name)
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("resampled", [True, False])
def test_record_conversion_round_trip(resampled):
    f = _record(np.random.default_rng(1))
    record = StepRecord(
        f["seq"],
        f["z"],
        f["z_ids"],
        f["ancestors"] if resampled else None,
        f["poses"],
        f["log_w"],
        f["slots"],
        f["associated"],
        f["new"],
    )
    msg = decode(encode("record", record_fields(record, prev_seq=9)), "record")
    assert msg["prev_seq"] == 9
    assert msg["ancestors"].shape == ((P,) if resampled else (0,))
    back = record_from(msg)
    assert back.seq == record.seq
    if resampled:
        np.testing.assert_array_equal(back.ancestors, record.ancestors)
        assert back.ancestors.dtype == np.int64
    else:
        assert back.ancestors is None
    for name in ("z", "z_ids", "poses", "log_w", "slots", "associated", "new"):
        got, want = getattr(back, name), getattr(record, name)
        assert got.dtype == want.dtype and got.shape == want.shape, name
        np.testing.assert_array_equal(got, want)


def _known(p: int) -> KnownSlices:
    f = _known_slices(np.random.default_rng(2))
    assoc = Association(f["slots"][:p], f["associated"][:p], f["new"][:p])
    return KnownSlices(assoc, f["mean"][:p], f["cov"][:p])


@pytest.mark.parametrize("p", [P, 1, 0])
def test_known_slices_conversion_round_trip(p):
    slices = _known(p)
    kind, fields = slices_fields(slices, map_seq=4)
    assert kind == "known_slices"
    msg = decode(encode(kind, fields), "known_slices")
    assert msg["map_seq"] == 4
    back = slices_from(msg)
    assert isinstance(back, KnownSlices)
    for name in ("slots", "associated", "new"):
        got, want = getattr(back.association, name), getattr(slices.association, name)
        assert got.dtype == want.dtype and got.shape == want.shape == (p, Z), name
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(back.mean, slices.mean)
    np.testing.assert_array_equal(back.cov, slices.cov)


def test_candidates_conversion_round_trip():
    slices = _cands()
    kind, fields = slices_fields(slices, map_seq=8)
    assert kind == "candidates"
    back = slices_from(decode(encode(kind, fields), ("known_slices", "candidates")))
    assert isinstance(back, Candidates)
    for name in ("slots", "mean", "cov", "count"):
        got, want = getattr(back, name), getattr(slices, name)
        assert got.dtype == want.dtype and got.shape == want.shape, name
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("unmatched_nis", [None, 12.5])
def test_filter_config_round_trips_with_and_without_its_unmatched_weight(unmatched_nis):
    """None (the new-landmark gate's p0) travels as 0, in a welcome and in a worker's job."""
    cfg = FilterConfig(association="unknown", gate_new=30.0, unmatched_nis=unmatched_nis)
    fields = valid_fields("welcome") | wire.filter_fields(cfg)
    assert wire.filter_from(decode(encode("welcome", fields), "welcome")) == cfg
    poses, cov, z = _job_arrays()
    moves = (np.array([[1.0, 0.1]]), np.array([0.025]))
    job = job_fields("robot_1", 3, 0, P, ROBOT, cfg, poses, cov, moves, z, _cands(), 2)
    assert job["unmatched_nis"] == (unmatched_nis or 0.0)
    back = decode(encode("track_job", job), "track_job")
    assert wire.filter_arg("unmatched_nis", back["unmatched_nis"]) == unmatched_nis


def _job_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(5)
    return rng.normal(size=(P, 3)), _spd(rng, (P,), 3), np.array([[2.0, 0.1], [4.5, -0.7]])


def _cands() -> Candidates:
    f = _candidates(np.random.default_rng(3))
    return Candidates(f["slots"], f["mean"], f["cov"], f["count"])


def test_track_job_with_sliced_rows_round_trip():
    slices = _known(P).rows(1, 3)
    kind, sub = slices_fields(slices, map_seq=2)
    fields = valid_fields("track_job") | {"lo": 1, "hi": 3, "slices": (kind, sub)}
    fields["poses"] = fields["poses"][1:3]
    fields["pose_cov"] = fields["pose_cov"][1:3]
    msg = decode(encode("track_job", fields), "track_job")
    check_rows(msg, msg["poses"].shape[0])
    assert msg["slices"].kind == "known_slices"
    assert slices_from(msg["slices"]).mean.shape == (2, Z, 2)


def test_result_conversion_round_trip():
    f = valid_fields("track_result")
    prop = Proposal(f["mean"], f["chol"], f["log_weight"])
    assoc = Association(f["slots"], f["associated"], f["new"])
    fields = result_fields("robot_1", 12, 5, prop, assoc)
    assert fields["hi"] == 5 + P
    fields["compute_s"] = 0.01
    msg = decode(encode("track_result", fields), "track_result")
    assert_matches(msg, "track_result", fields)
    check_rows(msg, P)
    assert tracked_from(msg, "resample_first").chol.shape == (P, 3, 3)
    with pytest.raises(WireError, match="drawing first needs the draws"):
        tracked_from(msg, "draw_first")


def test_a_draw_first_result_carries_the_draws_and_no_proposals():
    f = valid_fields("track_result")
    sample = Sample(f["mean"], f["log_weight"])
    assoc = Association(f["slots"], f["associated"], f["new"])
    fields = result_fields("robot_1", 12, 5, sample, assoc) | {"compute_s": 0.01}
    msg = decode(encode("track_result", fields), "track_result")
    assert msg["mean"].shape == (0, 3) and msg["chol"].shape == (0, 3, 3)
    got = tracked_from(msg, "draw_first")
    np.testing.assert_array_equal(got.poses, sample.poses)
    np.testing.assert_array_equal(got.log_weight, sample.log_weight)
    with pytest.raises(WireError, match="resampling first needs the proposals"):
        tracked_from(msg, "resample_first")
    # Draws for other rows than the weights' are refused.
    short = decode(encode("track_result", fields | {"sampled": f["mean"][:3]}), "track_result")
    with pytest.raises(WireError, match="drawing first needs the draws"):
        tracked_from(short, "draw_first")


@pytest.mark.parametrize(
    "motion",
    [
        MotionConfig("bicycle", 2.5, (0.3, 0.05), None),
        MotionConfig("unicycle", 0.0, (0.3, 0.05), 0.5),
        MotionConfig("ackermann", 2.83, (0.7, 0.1), 0.025, 0.76, 3.78, 0.5),
    ],
    ids=["bicycle", "unicycle", "ackermann"],
)
def test_robot_and_filter_conversion_round_trip(motion):
    robot = RobotModel(motion, SensorConfig(range_std_per_m=0.02), (1.0, 2.0, 3.0))
    cfg = FilterConfig(particles=64, seed=2**63 - 1, association="unknown")
    fields = {
        "robot": "r",
        "resume": False,
        **wire.robot_fields(robot),
        **wire.filter_fields(cfg),
        **wire.prior_fields(),
        "site": "",
        "site_version": -1,
    }
    msg = decode(encode("start", fields), "start")
    assert wire.robot_from(msg) == robot
    assert wire.filter_from(msg) == cfg
    assert wire.sensor_from(msg) == robot.sensor


def test_ack_helper():
    msg = decode(wire.ack(False, "x" * 5000), "ack")
    assert msg["ok"] is False and msg["detail"] == "x" * 4096
    assert decode(wire.ack(), "ack")["ok"] is True


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",  # a byte msgpack never uses
        b"\xff\xfe\x00garbage\x93",
        b"hello world",
        b"\xdd\xff\xff\xff\xff",  # an array claiming 4G items
        b"\xa4\xff\xfe\xfd\xfc",  # a string that is not UTF-8
        b"\x91" * 100_000 + b"\x00",  # nested too deep
        bytes(range(256)),
    ],
    ids=["empty", "c1", "garbage", "text", "huge-array", "bad-utf8", "deep", "all-bytes"],
)
def test_garbage_bytes(data):
    rejects(data, ALL_KINDS, r"not msgpack|not a map")


def test_empty_payload_names_the_problem():
    assert rejects(b"", "frame", "not msgpack").startswith("not msgpack: ")


@pytest.mark.parametrize(("kind", "nested"), CASES, ids=CASE_IDS)
def test_truncated(kind, nested):
    data = ENCODED[(kind, nested)]
    for cut in (1, 2, len(data) // 2, len(data) - 1):
        rejects(data[:cut], kind, r"not msgpack")
    rejects(data + b"\x00", kind, r"not msgpack")  # trailing bytes


@pytest.mark.parametrize("payload", ["a string", None, 5, [b"x"]])
def test_payload_not_bytes(payload):
    with pytest.raises(WireError, match="not bytes"):
        decode(payload, "frame")


@pytest.mark.parametrize(
    "raw", [[1, 2], 3, "frame", None, b"\x01", 1.5], ids=["list", "int", "str", "nil", "bin", "f"]
)
def test_not_a_map(raw):
    rejects(raw, ALL_KINDS, "not a map")


@pytest.mark.parametrize(
    "version", [0, 1, 15, 17, -1, 2**64 - 1, True, 16.0, "16", None, b"\x10", [16]]
)
def test_wrong_version(version):
    raw = unpacked("frame")
    raw["v"] = version
    rejects(raw, "frame", r"wire version .*speaks 16")


def test_missing_version():
    raw = unpacked("frame")
    del raw["v"]
    rejects(raw, "frame", r"wire version None")


def test_nested_version_checked():
    raw = unpacked("track_job")
    raw["slices"]["v"] = 1
    rejects(raw, "track_job", r"track_job\.slices: wire version 1")


@pytest.mark.parametrize("kind", ["nope", "", None, 3, "Frame", ["frame"]])
def test_unknown_or_bad_type(kind):
    raw = unpacked("frame")
    raw["type"] = kind
    rejects(raw, ALL_KINDS, r"message type .* expected")


def test_missing_type():
    raw = unpacked("frame")
    del raw["type"]
    rejects(raw, "frame", r"message type None, expected frame")


def test_type_not_expected():
    data = ENCODED[("ack", "known_slices")]
    rejects(data, "frame", r"message type 'ack', expected frame")
    rejects(data, ("frame", "pose"), r"expected frame or pose")
    assert decode(data, ("frame", "ack")).kind == "ack"
    # The nested message must be one of the nestable types.
    raw = unpacked("track_job")
    raw["slices"] = unpacked("record")
    rejects(raw, "track_job", r"track_job\.slices: message type 'record'")
    raw["slices"] = [1, 2]
    rejects(raw, "track_job", r"track_job\.slices: message is not a map")


@pytest.mark.parametrize(
    ("kind", "nested", "name"),
    [
        (k, n, name)
        for k, n in CASES
        for name in [*SCHEMAS[k].fields, *([NESTED[k][0]] if k in NESTED else [])]
        if name not in SCHEMAS[k].optional
    ],
)
def test_missing_field(kind, nested, name):
    raw = unpacked(kind, nested)
    del raw[name]
    rejects(raw, kind, rf"^{kind}\.{name}: missing$")


@pytest.mark.parametrize("nested", ["known_slices", "candidates"])
def test_missing_nested_field(nested):
    raw = unpacked("track_job", nested)
    del raw["slices"]["mean"]
    rejects(raw, "track_job", rf"track_job\.slices: {nested}\.mean: missing")


@pytest.mark.parametrize(("kind", "nested"), CASES, ids=CASE_IDS)
def test_unknown_field(kind, nested):
    raw = unpacked(kind, nested)
    raw["extra"] = 1
    rejects(raw, kind, r"unknown fields \['extra'\]")
    raw = unpacked(kind, nested)
    raw[b"v"] = 1  # a bytes key that looks like a known one
    rejects(raw, kind, r"unknown fields")


def test_unknown_nested_field():
    raw = unpacked("track_job")
    raw["slices"]["robot"] = "r"
    rejects(raw, "track_job", r"track_job\.slices: known_slices: unknown fields \['robot'\]")


def test_non_string_map_keys():
    for key in (1, -1, 1.5, True, None):
        raw = unpacked("frame")
        raw[key] = 0
        rejects(raw, "frame", r"not msgpack")
        raw = unpacked("frame")
        raw["z"][key] = 0  # inside an array
        rejects(raw, "frame", r"not msgpack")


@pytest.mark.parametrize(
    ("field", "dtype"),
    [
        ("z", "<f4"),
        ("z", ">f8"),
        ("z", "<i8"),
        ("z", "f8"),
        ("z", "float64"),
        ("z_ids", "<i4"),
        ("z_ids", ">i8"),
        ("z_ids", "<u8"),
        ("z_ids", "<f8"),
        ("z_ids", "|b1"),
        ("control", "|b1"),
        ("control", None),
        ("control", 8),
        ("control", b"<f8"),
    ],
)
def test_wrong_dtype(field, dtype):
    raw = unpacked("frame")
    raw[field]["dtype"] = dtype
    rejects(raw, "frame", rf"frame\.{field}: dtype .*, expected")


@pytest.mark.parametrize("dtype", ["|u1", "<i8", "<f8", "?"])
def test_wrong_bool_dtype(dtype):
    raw = unpacked("record")
    raw["new"]["dtype"] = dtype
    rejects(raw, "record", r"record\.new: dtype")


@pytest.mark.parametrize(
    "value",
    [
        [1.0, 2.0],
        b"\x00" * 16,
        "array",
        None,
        {"dtype": "<f8", "shape": [2]},
        {"dtype": "<f8", "shape": [2], "data": b"\x00" * 16, "order": "C"},
    ],
    ids=["list", "bytes", "str", "nil", "no-data", "extra-key"],
)
def test_array_not_an_array(value):
    raw = unpacked("frame")
    raw["control"] = value
    rejects(raw, "frame", r"frame\.control: expected an array")


@pytest.mark.parametrize(
    ("field", "shape"),
    [("z", [6]), ("z", [3, 2, 1]), ("z", []), ("control", [2, 1]), ("z_ids", [3, 1])],
)
def test_wrong_number_of_dimensions(field, shape):
    raw = unpacked("frame")
    raw[field]["shape"] = shape  # the data still fills it
    rejects(raw, "frame", rf"frame\.{field}: shape .*expected \d dimensions")


@pytest.mark.parametrize(
    "shape", [[-2, -3], [3, True], [3, 2.0], "3,2", None, [3, "2"], [2**24 + 1, 0]]
)
def test_bad_shape_entries(shape):
    raw = unpacked("frame")
    raw["z"]["shape"] = shape
    rejects(raw, "frame", r"frame\.z: shape")


def test_fixed_dimension_wrong():
    raw = unpacked("frame")
    raw["control"] = {"dtype": "<f8", "shape": [3], "data": np.zeros(3).tobytes()}
    rejects(raw, "frame", r"frame\.control: dimension is 3, expected 2")
    raw = unpacked("frame")
    raw["z"] = {"dtype": "<f8", "shape": [2, 3], "data": np.ones(6).tobytes()}
    rejects(raw, "frame", r"frame\.z: dimension is 3, expected 2")
    raw = unpacked("pose")
    raw["cov"] = {"dtype": "<f8", "shape": [3, 2], "data": np.ones(6).tobytes()}
    rejects(raw, "pose", r"pose\.cov: dimension is 2, expected 3")


def test_inconsistent_named_dimensions():
    raw = unpacked("frame")
    raw["z_ids"] = {"dtype": "<i8", "shape": [2], "data": np.zeros(2, np.int64).tobytes()}
    rejects(raw, "frame", r"frame\.z_ids: dimension Z is 2, but 3 elsewhere")
    raw = unpacked("record")
    raw["log_w"] = {"dtype": "<f8", "shape": [4], "data": np.zeros(4).tobytes()}
    rejects(raw, "record", r"record\.log_w: dimension P is 4, but 5 elsewhere")


def test_inconsistent_dimensions_across_nesting():
    for nested, field in (("known_slices", "mean"), ("candidates", "count")):
        raw = unpacked("track_job", nested)
        sub = raw["slices"]
        shape = [P - 1, *sub[field]["shape"][1:]]
        itemsize = 8
        sub[field] = {
            "dtype": sub[field]["dtype"],
            "shape": shape,
            "data": bytes(math.prod(shape) * itemsize),
        }
        rejects(raw, "track_job", rf"track_job\.slices: {nested}\.{field}: dimension P is 4")
    raw = unpacked("track_job")  # Z of the nested known_slices and of the job's z
    raw["slices"]["slots"] = {"dtype": "<i8", "shape": [P, Z + 1], "data": bytes(8 * P * (Z + 1))}
    rejects(raw, "track_job", r"known_slices\.slots: dimension Z is 4, but 3 elsewhere")


@pytest.mark.parametrize("delta", [-1, 1, -8, 8, -48])
def test_data_length_does_not_fill_shape(delta):
    raw = unpacked("frame")
    data = raw["z"]["data"]
    raw["z"]["data"] = data[:delta] if delta < 0 else data + bytes(delta)
    rejects(raw, "frame", r"frame\.z: \d+ bytes do not fill shape \[3, 2\]")


@pytest.mark.parametrize("data", ["text", None, [0.0, 1.0], 5])
def test_data_not_bytes(data):
    raw = unpacked("frame")
    raw["control"]["data"] = data
    rejects(raw, "frame", r"frame\.control: data must be bytes")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    ("kind", "field"),
    [("frame", "z"), ("frame", "control"), ("record", "log_w"), ("known_slices", "cov")],
)
def test_non_finite_array(bad, kind, field):
    raw = unpacked(kind)
    arr = np.frombuffer(raw[field]["data"], dtype="<f8").copy()
    arr[-1] = bad
    raw[field]["data"] = arr.tobytes()
    rejects(raw, kind, rf"{kind}\.{field}: NaN or infinite")


def test_non_finite_nested_array():
    raw = unpacked("track_job", "candidates")
    arr = np.frombuffer(raw["slices"]["mean"]["data"], dtype="<f8").copy()
    arr[3] = math.nan
    raw["slices"]["mean"]["data"] = arr.tobytes()
    rejects(raw, "track_job", r"track_job\.slices: candidates\.mean: NaN")


def test_nan_payload_bits_rejected():
    """Any NaN bit pattern (signalling, negative, with payload) is refused."""
    for bits in (0x7FF0000000000001, 0xFFF8000000000000, 0x7FF4000000000000):
        raw = unpacked("frame")
        raw["control"]["data"] = struct.pack("<Q", bits) + struct.pack("<d", 1.0)
        rejects(raw, "frame", r"frame\.control: NaN")


# Arrays of up to wire._SMALL values are checked in Python, larger ones by numpy: the same
# checks either way.
@pytest.mark.parametrize("rows", [3, wire._SMALL])  # z (rows, 2): 6 and 128 values
def test_value_checks_hold_for_small_and_large_arrays(rows):
    ids = np.arange(rows)
    big = valid_fields("frame") | {"z": np.full((rows, 2), 1e308), "z_ids": ids}
    # Finite values whose sum overflows are finite.
    np.testing.assert_array_equal(decode(encode("frame", big), "frame")["z"], big["z"])
    for bad in (math.nan, math.inf, -math.inf):
        for at in (0, -1):
            z = big["z"].copy()
            z.ravel()[at] = bad
            raw = msgpack.unpackb(encode("frame", big), raw=False)
            raw["z"]["data"] = z.tobytes()
            rejects(raw, "frame", r"frame\.z: NaN or infinite")
    for at in (0, -1):
        raw = msgpack.unpackb(encode("frame", big), raw=False)
        spoilt = ids.copy()
        spoilt[at] = ID_LIMIT
        raw["z_ids"]["data"] = spoilt.astype("<i8").tobytes()
        rejects(raw, "frame", r"frame\.z_ids: values must be below")
    record = valid_fields("record")
    p = record["poses"].shape[0]
    z = rows // p + 1  # associated (P, Z): small, or more than _SMALL values
    record |= {
        "z": np.zeros((z, 2)),
        "z_ids": np.arange(z),
        "slots": np.full((p, z), -1),
        "associated": np.zeros((p, z), bool),
        "new": np.zeros((p, z), bool),
    }
    for at in (0, -1):
        raw = msgpack.unpackb(encode("record", record), raw=False)
        flags = bytearray(raw["associated"]["data"])
        flags[at] = 2
        raw["associated"]["data"] = bytes(flags)
        rejects(raw, "record", r"record\.associated: booleans must be 0 or 1")
        raw = msgpack.unpackb(encode("record", record), raw=False)
        slots = np.full((p, z), -1)
        slots.ravel()[at] = -2
        raw["slots"]["data"] = slots.astype("<i8").tobytes()
        rejects(raw, "record", r"record\.slots: values below -1")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    ("kind", "field"),
    [
        ("frame", "t_s"),
        ("frame", "sent_s"),
        ("frame", "dt_s"),
        ("pose", "tracker_s"),
        ("hello", "wheelbase_m"),
        ("welcome", "gate_new"),
        ("track_result", "compute_s"),
    ],
)
def test_non_finite_scalar(bad, kind, field):
    raw = unpacked(kind)
    raw[field] = bad
    rejects(raw, kind, rf"{kind}\.{field}: must be finite")


@pytest.mark.parametrize("dt", [-0.1, -1e-300, -3600.0, 3600.5, 1e9])
def test_dt_out_of_range(dt):
    raw = unpacked("frame")
    raw["dt_s"] = dt
    rejects(raw, "frame", r"frame\.dt_s: .* is (below 0\.0|above 3600\.0)")


def test_dt_bounds_are_inclusive():
    for dt in (0.0, 3600.0):
        raw = unpacked("frame")
        raw["dt_s"] = dt
        assert decode(pack(raw), "frame")["dt_s"] == dt


@pytest.mark.parametrize(
    ("kind", "field", "value", "match"),
    [
        ("frame", "seq", -1, "below 0"),
        ("frame", "seq", -(2**63), "below 0"),
        ("frame", "seq", 2**62 + 1, "above"),
        ("pose", "seq", -1, "below 0"),
        ("pose", "map_seq", -2, "below -1"),
        ("pose", "particles", 0, "below 1"),
        ("record", "seq", -5, "below 0"),
        ("record", "prev_seq", -2, "below -1"),
        ("welcome", "particles", 0, "below 1"),
        ("welcome", "particles", (1 << 22) + 1, "above"),
        ("welcome", "seed", -1, "below 0"),
        ("welcome", "seed", 2**63, "above"),
        ("welcome", "resample_threshold", 1.5, "above 1.0"),
        ("track_job", "hi", 0, "below 1"),
        ("track_job", "lo", -1, "below 0"),
        ("map", "total", -1, "below 0"),
        ("hello", "range_std_m", -0.1, "below 0.0"),
        ("hello", "range_std_per_m", -0.01, "below 0.0"),
        ("pose", "workers_s", -1e-9, "below 0.0"),
    ],
)
def test_scalar_out_of_bounds(kind, field, value, match):
    raw = unpacked(kind)
    raw[field] = value
    rejects(raw, kind, rf"{kind}\.{field}: .*{re.escape(match)}")


@pytest.mark.parametrize(
    ("kind", "field", "value", "match"),
    [
        ("frame", "seq", True, "expected an integer, got bool"),
        ("frame", "seq", False, "expected an integer, got bool"),
        ("frame", "seq", 1.0, "expected an integer, got float"),
        ("frame", "seq", "1", "expected an integer, got str"),
        ("frame", "seq", None, "expected an integer"),
        ("frame", "t_s", True, "expected a number, got bool"),
        ("frame", "t_s", "3.0", "expected a number, got str"),
        ("frame", "t_s", b"\x00", "expected a number"),
        ("frame", "t_s", [1.0], "expected a number"),
        ("pose", "resampled", 1, "expected a boolean"),
        ("pose", "resampled", 0, "expected a boolean"),
        ("pose", "resampled", "true", "expected a boolean"),
        ("ack", "ok", 1.0, "expected a boolean"),
        ("ack", "ok", None, "expected a boolean"),
        ("ack", "detail", 5, "expected a string"),
        ("ack", "detail", b"bytes", "expected a string"),
        ("ack", "detail", "x" * 4097, "at most 4096"),
        ("hello", "motion_kind", "tricycle", "not one of bicycle, unicycle, ackermann"),
        ("welcome", "association", "Known", "not one of known, unknown"),
        ("welcome", "resampler", "", "not one of systematic, stratified"),
        ("map", "association", None, "expected a string"),
    ],
)
def test_scalar_wrong_type(kind, field, value, match):
    raw = unpacked(kind)
    raw[field] = value
    rejects(raw, kind, rf"{kind}\.{field}: .*{re.escape(match)}")


def test_ext_types_rejected():
    for value in (msgpack.ExtType(5, b"x"), msgpack.Timestamp(1, 0)):
        raw = unpacked("pose")
        raw["seq"] = value
        rejects(raw, "pose", r"pose\.seq: expected an integer")
        raw = unpacked("pose")
        raw["mean"] = value
        rejects(raw, "pose", r"pose\.mean: expected an array")


@pytest.mark.parametrize(
    "name",
    [
        "a/b",
        "robot*",
        "*",
        "**",
        "r$",
        "r?x",
        "",
        "x" * 65,
        "robot 1",
        "r\n",
        "robot_1\n",
        "é",
        "workers",
        "services",
    ],
)
@pytest.mark.parametrize("kind", ["hello", "pose", "track_job", "map"])
def test_bad_robot_name(kind, name):
    raw = unpacked(kind)
    raw["robot"] = name
    rejects(raw, kind, rf"{kind}\.robot: (robot id|expected a string)")


@pytest.mark.parametrize("value", [None, 5, b"robot_1", ["robot_1"]])
def test_robot_name_not_a_string(value):
    raw = unpacked("hello")
    raw["robot"] = value
    rejects(raw, "hello", r"hello\.robot: expected a string")


def test_good_robot_names_accepted():
    for name in ("a", "R2-D2_x", "x" * 64, "0", "-", "Workers"):
        raw = unpacked("pose")
        raw["robot"] = name
        assert decode(pack(raw), "pose")["robot"] == name


@pytest.mark.parametrize("value", [2, 3, 128, 255])
def test_booleans_not_zero_or_one(value):
    raw = unpacked("record")
    data = bytearray(raw["associated"]["data"])
    data[4] = value
    raw["associated"]["data"] = bytes(data)
    rejects(raw, "record", r"record\.associated: booleans must be 0 or 1")
    raw = unpacked("track_job")
    data = bytearray(raw["slices"]["new"]["data"])
    data[0] = value
    raw["slices"]["new"]["data"] = bytes(data)
    rejects(raw, "track_job", r"known_slices\.new: booleans must be 0 or 1")


def _set_ints(raw: dict, field: str, index: int, value: int) -> None:
    arr = np.frombuffer(raw[field]["data"], dtype="<i8").copy()
    arr.reshape(-1)[index] = value
    raw[field]["data"] = arr.tobytes()


@pytest.mark.parametrize(
    ("kind", "field", "value", "match"),
    [
        ("record", "ancestors", P, f"values must be below {P}"),
        ("record", "ancestors", 2**63 - 1, f"values must be below {P}"),
        ("record", "ancestors", -1, "values below 0"),
        ("record", "slots", -2, "values below -1"),
        ("record", "slots", -(2**63), "values below -1"),
        ("track_result", "slots", -2, "values below -1"),
        ("known_slices", "slots", -3, "values below -1"),
        ("candidates", "slots", -2, "values below -1"),
        ("candidates", "count", -1, "values below 0"),
    ],
)
def test_int_array_out_of_bounds(kind, field, value, match):
    raw = unpacked(kind)
    _set_ints(raw, field, 0, value)
    rejects(raw, kind, rf"{kind}\.{field}: {re.escape(match)}")


def test_int_array_bounds_are_tight():
    raw = unpacked("record")
    _set_ints(raw, "ancestors", 0, P - 1)
    _set_ints(raw, "slots", 0, -1)
    msg = decode(pack(raw), "record")
    assert msg["ancestors"][0] == P - 1 and msg["slots"][0, 0] == -1
    raw = unpacked("frame")  # z_ids and map ids have no bounds
    _set_ints(raw, "z_ids", 0, -(2**63))
    assert decode(pack(raw), "frame")["z_ids"][0] == -(2**63)


def test_ancestors_with_no_particles():
    raw = unpacked("record")
    # No particles: every ancestor is out of range.
    for name in ("poses", "log_w", "slots", "associated", "new"):
        shape = [0, *raw[name]["shape"][1:]]
        raw[name] = {"dtype": raw[name]["dtype"], "shape": shape, "data": b""}
    rejects(raw, "record", r"record\.ancestors: values must be below 0")


def test_oversized_frame():
    z_count = 50_000  # 24 bytes an observation: about 1.2 MB, over the 1 MiB limit
    fields = valid_fields("frame") | {
        "z": np.column_stack([np.ones(z_count), np.zeros(z_count)]),
        "z_ids": np.arange(z_count),
    }
    with pytest.raises(WireError, match=r"exceeds the limit of 1048576"):
        encode("frame", fields)  # nothing invalid leaves
    data = msgpack.packb(wire._encode_fields("frame", fields), use_bin_type=True)
    assert len(data) > MIB
    rejects(data, "frame", r"payload of \d+ bytes exceeds the limit of 1048576")
    # Expecting a type with a larger limit too: the frame's own limit still applies.
    rejects(data, ("frame", "record"), r"frame of \d+ bytes exceeds its limit")
    # The same observations fit in a record's 256 MiB.
    record = valid_fields("record") | {"z": fields["z"], "z_ids": fields["z_ids"]}
    for name in ("slots", "associated", "new"):
        record[name] = np.zeros((P, z_count), dtype=record[name].dtype)
    assert decode(encode("record", record), "record")["z"].shape == (z_count, 2)


def test_frame_just_under_limit_accepted():
    z_count = 43_000
    fields = valid_fields("frame") | {
        "z": np.ones((z_count, 2)),
        "z_ids": np.arange(z_count),
    }
    data = encode("frame", fields)
    assert MIB - 20_000 < len(data) <= MIB
    assert decode(data, "frame")["z"].shape == (z_count, 2)


def test_oversized_rejected_before_parsing(monkeypatch):
    def boom(*args, **kwargs):
        raise AssertionError("parsed a payload over the size limit")

    monkeypatch.setattr(wire.msgpack, "unpackb", boom)
    huge = bytes(256 * MIB + 1)
    rejects(huge, ALL_KINDS, rf"payload of {256 * MIB + 1} bytes exceeds the limit of {256 * MIB}")
    rejects(bytes(MIB + 1), "frame", r"exceeds the limit of 1048576")
    rejects(bytes(64 * 1024 + 1), ("hello", "ack", "pose"), r"exceeds the limit of 65536")
    # Counted in bytes, whatever the item size of the buffer.
    wide = memoryview(np.zeros(MIB // 8 + 1))
    assert len(wide) < MIB < wide.nbytes
    rejects(wide, "frame", r"exceeds the limit of 1048576")


def test_encode_refuses_invalid_fields():
    with pytest.raises(WireError, match="unknown message type"):
        encode("nope", {})
    with pytest.raises(WireError, match=r"frame\.seq: missing"):
        encode("frame", {k: v for k, v in valid_fields("frame").items() if k != "seq"})
    with pytest.raises(WireError, match=r"frame\.dt_s"):
        encode("frame", valid_fields("frame") | {"dt_s": -1.0})
    with pytest.raises(WireError, match=r"frame\.z: NaN"):
        encode("frame", valid_fields("frame") | {"z": [[1.0, math.nan]] * 3})
    with pytest.raises(WireError, match=r"frame\.z_ids: dimension Z"):
        encode("frame", valid_fields("frame") | {"z_ids": [1, 2]})
    with pytest.raises(WireError, match=r"pose\.robot"):
        encode("pose", valid_fields("pose") | {"robot": "a/b"})
    job = valid_fields("track_job")
    with pytest.raises(WireError, match=r"track_job\.slices: cannot nest 'record'"):
        encode("track_job", job | {"slices": ("record", valid_fields("record"))})
    with pytest.raises(WireError, match=r"track_job\.slices: missing"):
        encode("track_job", {k: v for k, v in job.items() if k != "slices"})


# --- cross-field checks (fastslam.net.messages) --------------------------------------------------


def _decoded(kind: str, **changes) -> Message:
    return decode(encode(kind, valid_fields(kind) | changes), kind)


def test_record_from_accepts_valid():
    record = record_from(_decoded("record"))
    assert record.seq == 12 and record.ancestors.tolist() == [0, 0, 2, 3, 3]


@pytest.mark.parametrize("count", [1, 3, 4, 6])
def test_record_ancestor_count_not_zero_or_p(count):
    rejects_from = _decoded("record", ancestors=np.zeros(count, dtype=np.int64))
    with pytest.raises(WireError, match=rf"record\.ancestors: {count} entries for {P} particles"):
        record_from(rejects_from)


@pytest.mark.parametrize(("seq", "prev"), [(12, 12), (12, 13), (0, 0), (5, 2**40)])
def test_record_prev_seq_not_below_seq(seq, prev):
    with pytest.raises(WireError, match=r"record\.prev_seq must be below seq"):
        record_from(_decoded("record", seq=seq, prev_seq=prev))


def test_record_first_has_prev_minus_one():
    assert record_from(_decoded("record", seq=0, prev_seq=-1)).seq == 0


def test_record_associated_and_new():
    f = valid_fields("record")
    new = f["new"].copy()
    new[2, 0] = True  # associated too
    with pytest.raises(WireError, match="both associated and new"):
        record_from(_decoded("record", new=new))


def test_record_associated_without_slot():
    slots = valid_fields("record")["slots"].copy()
    slots[1, 0] = -1
    with pytest.raises(WireError, match=r"record\.slots: an associated observation without"):
        record_from(_decoded("record", slots=slots))


def test_frame_negative_range():
    z = np.array([[2.0, 0.1], [-0.01, 0.0], [1.0, 1.0]])
    with pytest.raises(WireError, match=r"frame\.z: negative range"):
        frame_from(_decoded("frame", z=z))
    assert frame_from(_decoded("frame", z=np.abs(z) * [0, 1])).z[:, 0].tolist() == [0, 0, 0]


@pytest.mark.parametrize(("lo", "hi", "rows"), [(0, 5, 4), (0, 5, 6), (3, 4, 2), (5, 10, 0)])
def test_shard_rows_mismatch(lo, hi, rows):
    msg = _decoded("track_result", lo=lo, hi=hi)
    with pytest.raises(WireError, match=rf"lo\.\.hi spans {hi - lo} rows, carries {rows}"):
        check_rows(msg, rows)
    check_rows(msg, hi - lo)


def test_known_slices_associated_and_new():
    f = valid_fields("known_slices")
    with pytest.raises(WireError, match="known_slices: an observation both associated and new"):
        slices_from(_decoded("known_slices", new=f["associated"]))


@pytest.mark.parametrize(("row", "col", "slot"), [(0, 3, 4), (2, 0, 0), (4, 1, 7)])
def test_candidate_slot_beyond_count(row, col, slot):
    slots = valid_fields("candidates")["slots"].copy()
    slots[row, col] = slot
    with pytest.raises(WireError, match=r"candidates\.slots: a slot beyond"):
        slices_from(_decoded("candidates", slots=slots))


def test_candidate_slot_at_last_landmark_accepted():
    slots = valid_fields("candidates")["slots"].copy()
    slots[0, 3] = 3  # count is 4
    assert slices_from(_decoded("candidates", slots=slots)).slots[0, 3] == 3


def test_config_checks_raise_wire_errors():
    with pytest.raises(WireError, match=r"hello: .*wheelbase_m"):
        wire.robot_from(_decoded("hello", motion_kind="bicycle", wheelbase_m=0.0))
    with pytest.raises(WireError, match=r"hello: .*range_std_m"):
        wire.robot_from(_decoded("hello", range_std_m=0.0))
    with pytest.raises(WireError, match=r"welcome: gates"):
        wire.filter_from(_decoded("welcome", gate_accept=30.0, gate_new=20.0))
    with pytest.raises(WireError, match=r"track_job: .*fov_rad"):
        wire.sensor_from(_decoded("track_job", fov_rad=0.0))
    assert wire.robot_from(_decoded("hello", noise_window_s=0.0)).motion.noise_window_s is None


# --- property tests: the decoder never fails other than with WireError ------------------------

EXPECTED_SETS = [(k,) for k in ALL_KINDS] + [("known_slices", "candidates"), ALL_KINDS]
PROPERTY = settings(
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
# Examples for each strategy; their sum is the number of random messages thrown at the decoder.
BUDGET = {"bytes": 3500, "structures": 1500, "mutated": 3000, "valid": 800, "bitflips": 2200}


def _run(name: str, strategy, check) -> int:
    """Run the property `check` on `BUDGET[name]` examples; return how many ran."""
    calls = 0

    @settings(PROPERTY, max_examples=BUDGET[name])
    @given(strategy)
    def prop(example):
        nonlocal calls
        calls += 1
        check(example)

    prop()
    assert calls >= BUDGET[name] * 0.95, f"{name}: only {calls} examples"
    return calls


def test_every_budgeted_property_runs_and_they_sum_over_ten_thousand():
    """The budget is what the property tests below run (each checks it ran 95 % of its
    examples): no entry without a test that runs it, no test without an entry."""
    used = re.findall(r'_run\("(\w+)"', Path(__file__).read_text(encoding="utf-8"))
    assert sorted(used) == sorted(BUDGET)
    assert sum(BUDGET.values()) >= 10_000


expected_sets = st.sampled_from(EXPECTED_SETS)
# Strategies built once (building them inside every draw costs more than drawing).
_ONE_OF: dict[tuple, st.SearchStrategy] = {}


def _one_of(items) -> st.SearchStrategy:
    """st.sampled_from(items), built once per (hashable) tuple of items."""
    key = tuple(items)
    if key not in _ONE_OF:
        _ONE_OF[key] = st.sampled_from(key)
    return _ONE_OF[key]


_ints = functools.cache(st.integers)
_ints_bytes = functools.cache(
    lambda lo, hi=None: st.binary(min_size=lo, max_size=lo if hi is None else hi)
)
_field_lists = functools.cache(
    lambda names: st.lists(st.sampled_from(names), unique=True, max_size=4)
)
_short_text = st.text(max_size=6)
_shapes = st.lists(st.integers(-1, 8), max_size=5)


def test_random_bytes_property():
    strategy = st.tuples(st.binary(max_size=600), expected_sets)
    _run("bytes", strategy, lambda ex: check_decoder(*ex))


_scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=16)
    | st.binary(max_size=64)
    | st.sampled_from([1, 0, -1, 2, math.nan, math.inf, "<f8", "<i8", "|b1", "v", "type"])
)
_arrays = st.fixed_dictionaries(
    {
        "dtype": st.sampled_from(["<f8", "<i8", "|b1", "<f4", ">f8", "<i4", "|u1"]) | _scalars,
        "shape": st.lists(st.integers(-1, 6), max_size=4) | _scalars,
        "data": st.binary(max_size=200) | _scalars,
    }
)
_values = st.recursive(
    _scalars | _arrays,
    lambda inner: (
        st.lists(inner, max_size=3)
        | st.dictionaries(st.text(max_size=8) | st.binary(max_size=4), inner, max_size=3)
    ),
    max_leaves=8,
)


@st.composite
def _structures(draw):
    """Random msgpack values, half of them shaped like messages (a version, a type, a few
    field names of that type with random values)."""
    expected = draw(expected_sets)
    if draw(st.booleans()):
        return pack(draw(_values)), expected
    kind = draw(_one_of(ALL_KINDS))
    raw = {"v": draw(_one_of([1, 1, 1, 0, 2, True, 1.0])), "type": kind}
    names = [*SCHEMAS[kind].fields, *([NESTED[kind][0]] if kind in NESTED else [])]
    for name in draw(_field_lists(tuple(names))):
        raw[name] = draw(_values)
    return pack(raw), expected


def test_random_structures_property():
    _run("structures", _structures(), lambda ex: check_decoder(*ex))


SPECIAL = [
    math.nan,
    math.inf,
    -math.inf,
    -0.0,
    1e308,
    5e-324,
    -1,
    -2,
    0,
    1,
    2**62 + 1,
    2**63,
    2**64 - 1,
    -(2**63),
    True,
    False,
    1.0,
    1.5,
    "",
    "x",
    "a/b",
    "workers",
    "known",
    None,
    b"",
    [],
    {},
]
_special = st.sampled_from(SPECIAL)
_bad_versions = st.sampled_from(
    [v for v in [*SPECIAL, "2", 2.0, True, 1] if not (type(v) is int and v == 2)]
)
_ARRAY_OPS = ["dtype", "shape", "data_random", "data_special", "data_length", "array_extra"]
_OPS = ["delete", "add_unknown", "replace", "special", "version", "type", *_ARRAY_OPS * 2]


def _containers(raw: dict, kind: str, nested: str) -> list[tuple[dict, str]]:
    out = [(raw, kind)]
    if kind in NESTED and isinstance(raw.get("slices"), dict):
        out.append((raw["slices"], nested))
    return out


@st.composite
def _mutated(draw):
    """A valid message with one to three fields deleted, added, retyped or spoiled. Returns
    the bytes, the expected types, and whether the message must be refused."""
    kind, nested = draw(_one_of(CASES))
    raw = unpacked(kind, nested)
    n_ops = draw(_one_of([1, 1, 1, 2, 3]))
    must_reject = False
    for _ in range(n_ops):
        containers = _containers(raw, kind, nested)
        target, tkind = containers[draw(_ints(0, len(containers) - 1))]
        schema = SCHEMAS[tkind]
        names = [*schema.fields, *([NESTED[tkind][0]] if tkind in NESTED else [])]
        arrays = [n for n, s in schema.fields.items() if isinstance(s, Arr)]
        op = draw(_one_of(_OPS))
        if op in _ARRAY_OPS and not arrays:
            op = "special"
        if op in _ARRAY_OPS:
            name = draw(_one_of(arrays))
            if not isinstance(target.get(name), dict):
                target[name] = {"dtype": "<f8", "shape": [0], "data": b""}
            arr, spec = target[name], schema.fields[name]
            arr = target[name] = dict(arr)
            sure = False
            if op == "dtype":
                new = draw(_one_of(["<f8", "<i8", "|b1", "<f4", ">f8", "<u8", "?", ""]))
                sure = new != spec.dtype
                arr["dtype"] = new
            elif op == "shape":
                arr["shape"] = draw(_shapes)
            elif op == "data_random":
                data = arr.get("data")
                n = len(data) if isinstance(data, bytes) else 8
                arr["data"] = draw(_ints_bytes(n))
            elif op == "data_special":
                data = bytearray(arr["data"]) if isinstance(arr.get("data"), bytes) else None
                if data and spec.dtype == "|b1":
                    data[draw(_ints(0, len(data) - 1))] = draw(_ints(0, 255))
                elif data and len(data) >= 8:
                    i = 8 * draw(_ints(0, len(data) // 8 - 1))
                    value = draw(_one_of([*SPECIAL[:6], -2, -1, P, 2**62]))
                    fmt = "<d" if isinstance(value, float) else "<q"
                    data[i : i + 8] = struct.pack(fmt, value)
                if data is not None:
                    arr["data"] = bytes(data)
            elif op == "data_length":
                data = arr.get("data")
                if isinstance(data, bytes):
                    k = draw(_ints(1, 9))
                    arr["data"] = data[:-k] if data and draw(st.booleans()) else data + bytes(k)
                    sure = True
            else:  # array_extra
                arr[draw(_one_of(["order", "v", "type", "strides"]))] = 0
                sure = True
        elif op == "delete":
            name = draw(_one_of(["v", "type", *names]))
            sure = name in target
            target.pop(name, None)
        elif op == "add_unknown":
            name = "~" + draw(_short_text)  # no field name starts with "~"
            target[name] = draw(_scalars)
            sure = True
        elif op == "replace":
            target[draw(_one_of(names))] = draw(_values)
            sure = False
        elif op == "special":
            target[draw(_one_of(names))] = draw(_special)
            sure = False
        elif op == "version":
            target["v"] = draw(_bad_versions)
            sure = True
        else:  # type
            new = draw(_one_of([*ALL_KINDS, "nope", "", None, 1]))
            sure = new != tkind
            target["type"] = new
        must_reject = must_reject or (sure and n_ops == 1)
    expected = (kind,) if draw(_ints(0, 3)) else ALL_KINDS
    return pack(raw), expected, must_reject


def _check_mutated(example):
    data, expected, must_reject = example
    msg = check_decoder(data, expected)
    assert not (must_reject and msg is not None), "a spoiled message was accepted"


def test_mutated_messages_property():
    _run("mutated", _mutated(), _check_mutated)


def _scalar_strategy(spec: Num | Str):
    if isinstance(spec, Str):
        if spec.choices is not None:
            return st.sampled_from(spec.choices)
        if spec.name:
            names = st.from_regex(NAME_RE, fullmatch=True).filter(lambda s: s not in RESERVED)
            return names | st.just("") if spec.empty else names
        return st.text(max_size=40) | st.just("é" * spec.max_len)
    if spec.kind is bool:
        return st.booleans()
    if spec.kind is int:
        lo = -(2**63) if spec.lo is None else int(spec.lo)
        hi = 2**64 - 1 if spec.hi is None else int(spec.hi)
        return st.integers(lo, hi)
    return st.floats(spec.lo, spec.hi, allow_nan=False, allow_infinity=False)


def _array_strategy(spec: Arr, shape: tuple[int, ...], dims: dict):
    if spec.dtype == "<f8":
        elements = st.floats(allow_nan=False, allow_infinity=False)
    elif spec.dtype == "<i8":
        lo = -(2**63) if spec.lo is None else spec.lo
        hi = spec.hi if isinstance(spec.hi, int | None) else dims[spec.hi]
        hi = 2**63 - 1 if hi is None else hi - 1
        elements = st.integers(lo, hi) if lo <= hi else st.just(lo)  # empty if lo > hi
    else:
        elements = st.booleans()
    return hnp.arrays(NUMPY_DTYPE[spec.dtype], shape, elements=elements)


def _draw_fields(draw, kind: str, dims: dict) -> dict:
    out = {}
    for name, spec in SCHEMAS[kind].fields.items():
        if isinstance(spec, Arr):
            shape = []
            for dim in spec.shape:
                if isinstance(dim, int):
                    shape.append(dim)
                elif isinstance(spec.hi, str) and dims.get(spec.hi) == 0:
                    shape.append(dims.setdefault(dim, 0))  # no value is below 0
                else:
                    shape.append(dims.setdefault(dim, draw(_ints(0, 3))))
            out[name] = draw(_array_strategy(spec, tuple(shape), dims))
        else:
            out[name] = draw(_scalar_strategy(spec))
    return out


@st.composite
def _valid_messages(draw):
    """Any message the schema allows: random sizes (0 included) and values (extremes too)."""
    kind = draw(_one_of(ALL_KINDS))
    dims: dict[str, int] = {}
    fields = _draw_fields(draw, kind, dims)
    if kind in NESTED:
        sub = draw(_one_of(NESTED[kind][1]))
        fields[NESTED[kind][0]] = (sub, _draw_fields(draw, sub, dims))
    return kind, fields


def _check_valid(example):
    kind, fields = example
    data = encode(kind, fields)  # must not raise: the fields are valid
    msg = check_decoder(data, (kind,))
    assert msg is not None, "a valid message was refused"
    assert_matches(msg, kind, fields)


def test_valid_messages_property():
    _run("valid", _valid_messages(), _check_valid)


@st.composite
def _bitflipped(draw):
    """A valid message's bytes with a few bytes overwritten, inserted or deleted."""
    case = draw(_one_of(CASES))
    data = bytearray(ENCODED[case])
    for _ in range(draw(_ints(1, 4))):
        i = draw(_ints(0, len(data) - 1))
        op = draw(_one_of(["set", "set", "insert", "delete"]))
        if op == "set":
            data[i] = draw(_ints(0, 255))
        elif op == "insert":
            data[i:i] = draw(_ints_bytes(1, 4))
        elif len(data) > 1:
            del data[i : i + draw(_ints(1, 4))]
    return bytes(data), draw(_one_of([(case[0],), ALL_KINDS]))


def test_bitflipped_messages_property():
    _run("bitflips", _bitflipped(), lambda ex: check_decoder(*ex))


def test_check_decoder_catches_invalid_messages():
    """The property's oracle is not vacuous: it fails on a message that breaks the schema."""
    good = decode(ENCODED[("record", "known_slices")], "record")
    fields = dict(good.fields)
    fields["ancestors"] = np.array([0, 1, 2, 3, P])
    with pytest.raises(AssertionError):
        assert_conforms(Message("record", fields), ("record",))
    fields = dict(good.fields) | {"log_w": good["log_w"].astype(np.float32)}
    with pytest.raises(AssertionError):
        assert_conforms(Message("record", fields), ("record",))
    with pytest.raises(AssertionError):
        assert_conforms(Message("record", dict(good.fields) | {"extra": 1}), ("record",))
    with pytest.raises(AssertionError):
        assert_conforms(good, ("frame",))
    pose = decode(ENCODED[("pose", "known_slices")], "pose")
    with pytest.raises(AssertionError):
        assert_conforms(Message("pose", dict(pose.fields) | {"robot": "workers"}), ("pose",))
    with pytest.raises(AssertionError):
        assert_same(pose, Message("pose", dict(pose.fields) | {"t_s": -pose["t_s"]}))


def test_the_suite_checks_every_encoded_message():
    """The tests run with the sender's check on (tests/conftest.py), so a message that does not
    decode is caught where it is made; services run without it (the receiver checks)."""
    assert wire.CHECK_ENCODED
    import subprocess
    import sys

    off = subprocess.run(
        [sys.executable, "-c", "from fastslam.net import wire; print(wire.CHECK_ENCODED)"],
        capture_output=True,
        text=True,
        env={k: v for k, v in __import__("os").environ.items() if k != "FASTSLAM_WIRE_CHECK"},
        check=True,
    )
    assert off.stdout.strip() == "False"


@pytest.mark.parametrize(("kind", "nested"), CASES, ids=CASE_IDS)
def test_the_packers_buffer_is_sized_for_the_whole_message(kind, nested):
    # Sized at the start, msgpack's buffer never grows (growing, a large one crosses glibc's
    # mmap threshold on every call): the bound holds for every message type.
    raw = wire._encode_fields(kind, valid_fields(kind, nested))
    assert len(msgpack.packb(raw, use_bin_type=True)) <= wire._packed_bound(raw)


def test_the_packers_bound_follows_the_arrays_on_a_large_message():
    # 100,000 landmarks (4.8 MB of arrays): the bound covers the bytes and is not far above
    # them, so the buffer is neither regrown nor much larger than the message.
    m = 100_000
    rng = np.random.default_rng(5)
    fields = {
        "robot": "robot1", "map_seq": 3, "association": "known", "total": m, "start": 0,
        "ids": np.arange(m), "mean": rng.normal(size=(m, 2)), "cov": _spd(rng, (m,), 2),
    }  # fmt: skip
    raw = wire._encode_fields("map", fields)
    packed = len(msgpack.packb(raw, use_bin_type=True))
    assert packed <= wire._packed_bound(raw) <= packed + 4096
    assert wire.decode(wire.encode("map", fields), "map")["ids"].shape == (m,)


def test_a_site_merge_without_inherited_covariances():
    """The inherited covariances are optional (a ROS 2 robot, unknown association): without
    them the message decodes without them; with one of the two arrays' lengths differing it
    is refused."""
    fields = valid_fields("site_merge", None)
    bare = {k: v for k, v in fields.items() if not k.startswith("inherited")}
    msg = decode(encode("site_merge", bare), "site_merge")
    assert "inherited_ids" not in msg.fields and msg["last_seq"] == 41
    uneven = dict(fields, inherited_ids=np.array([2, 5, 9]))
    with pytest.raises(WireError, match="dimension K"):
        decode(encode("site_merge", uneven), "site_merge")


def test_a_request_naming_another_robot_or_site_than_its_key_is_refused():
    fields = {"robot": "robot1", "site": "yard", "association": "known", "site_version": -1}
    data = wire.encode("site_open", fields)
    assert wire.decode_on_key(data, "site_open", "site", "yard")["robot"] == "robot1"
    with pytest.raises(wire.WireError, match=r"site_open\.site 'yard' on the key of 'dock'"):
        wire.decode_on_key(data, "site_open", "site", "dock")
    with pytest.raises(wire.WireError, match=r"site_open\.robot 'robot1' on the key of 'r2'"):
        wire.decode_on_key(data, "site_open", "robot", "r2")
