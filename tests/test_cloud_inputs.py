"""Bad input on every key of a running cloud is rejected (a reply saying why, a logged error,
a counter) and changes nothing: the run it was thrown at still equals the onboard run. Then a
client that is not part of the project, written from docs/wire.md's schema alone (zenoh,
msgpack and numpy, no fastslam import), gets the pose and the map and decodes them."""

import re
import threading

import msgpack
import numpy as np
import pytest
import zenoh

from fastslam.core.frames import Frame
from fastslam.evaluation.outputs import read_map_json, read_tum
from fastslam.net import wire
from fastslam.net.messages import frame_fields
from tests.cloud_harness import Cloud, assert_same_run, onboard, wait_until

MAX_TIME_S = 40.0
PARTICLES = 30
SEED = 2
ROBOT = "robot1"


def mutate(data: bytes, **changes) -> bytes:
    raw = msgpack.unpackb(data)
    for key, value in changes.items():
        if value is None:
            raw.pop(key)
        else:
            raw[key] = value
    return msgpack.packb(raw, use_bin_type=True)


def array(dtype: str, shape: list[int], values) -> dict:
    return {"dtype": dtype, "shape": shape, "data": np.asarray(values).astype(dtype).tobytes()}


def bad_frames() -> dict[str, bytes]:
    good = wire.encode(
        "frame", frame_fields(Frame.make(10**9, 1.0, 0.025, [3.0, 0.0], [[5.0, 0.1]], [1]), 0.0)
    )
    return {
        "garbage": b"\x00\xffnot a message",
        "empty": b"",
        "wrong version": mutate(good, v=1),
        "wrong type": mutate(good, type="pose"),
        "missing field": mutate(good, control=None),
        "wrong dtype": mutate(good, control=array("<f4", [2], [3.0, 0.0])),
        "wrong shape": mutate(good, z=array("<f8", [1, 3], [[5.0, 0.1, 0.0]])),
        "NaN": mutate(good, z=array("<f8", [1, 2], [[np.nan, 0.1]])),
        "inf": mutate(good, control=array("<f8", [2], [np.inf, 0.0])),
        "negative dt": mutate(good, dt_s=-0.025),
        "oversized": mutate(
            good,
            z=array("<f8", [70_000, 2], np.ones((70_000, 2))),
            z_ids=array("<i8", [70_000], np.ones(70_000)),
        ),
        "repeated": mutate(good, seq=0),
        "out of order": good,
    }


def query(session, key: str, payload: bytes = b"", timeout_s: float = 10.0) -> list[bytes]:
    return [
        r.ok.payload.to_bytes()
        for r in session.get(key, payload=payload, timeout=timeout_s)
        if r.ok
    ]


def refused(replies: list[bytes]) -> str:
    assert len(replies) == 1, replies
    msg = msgpack.unpackb(replies[0])
    assert msg["type"] == "ack" and msg["ok"] is False, msg
    return msg["detail"]


@pytest.fixture(scope="module")
def attacked_run(tmp_path_factory):
    """A run with every kind of bad input thrown at every key while it goes on."""
    tmp = tmp_path_factory.mktemp("inputs")
    cloud = Cloud(tmp / "logs")
    out = tmp / "out"
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper")
        cloud.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", SEED)
        cloud.worker("w0")
        session = cloud.client()
        seen = {"seq": -1}
        progress = threading.Event()

        def on_pose(sample):
            try:
                msg = msgpack.unpackb(sample.payload.to_bytes())
            except ValueError:
                return  # the garbage this test itself puts on the pose key below
            if isinstance(msg, dict) and msg.get("type") == "pose":
                seen["seq"] = max(seen["seq"], msg["seq"])
                if seen["seq"] >= 100:
                    progress.set()

        sub = session.declare_subscriber(f"fastslam/{ROBOT}/pose", on_pose)
        cloud.robot(out, MAX_TIME_S, SEED, "--realtime-factor", 8)
        assert progress.wait(60), cloud.tails()
        details = {}
        # Zenoh drops a put whose queue is full unless told to block (its default for put is
        # CongestionControl.DROP); the 1.7 MB frame fills that queue, and what came after it
        # was lost before it reached the tracker. Every bad input must arrive to be rejected.
        attack = session.declare_publisher(
            f"fastslam/{ROBOT}/frame", congestion_control=zenoh.CongestionControl.BLOCK
        )
        for data in bad_frames().values():
            attack.put(data)
        attack.undeclare()
        session.put(
            f"fastslam/{ROBOT}/pose",
            b"garbage pose for the robot",
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        record = wire.encode("ack", {"ok": True, "detail": ""})
        # The rows request below asks for the maps before any record (map_seq -1), which the
        # mapper keeps only until `cloud_mapper.rows.HISTORY` newer ones are applied; its
        # applier takes the CPU that the rest leave (SCHED_IDLE), so on a busy machine they
        # may not be yet. Frames 0-100 hold more observation frames than that, a record each.
        newer = f"fastslam/{ROBOT}/map?min_seq=100&count=1"  # waited for 10 s at most

        def applied_past() -> bool:
            replies = query(session, newer, timeout_s=15)
            return bool(replies) and msgpack.unpackb(replies[0])["type"] == "map"

        wait_until(applied_past, 90.0, "the mapper to apply the records up to frame 100")
        for key, payload in {
            f"fastslam/{ROBOT}/session": b"garbage",
            f"fastslam/{ROBOT}/mapper/start": mutate(record, v=0),
            f"fastslam/{ROBOT}/mapper/record": record,
            f"fastslam/{ROBOT}/mapper/slices": b"\x93\x01\x02",
            f"fastslam/{ROBOT}/mapper/rows": wire.encode(
                "rows_request",
                {"robot": ROBOT, "map_seq": -1, "rows": [0], "with_prior": False},
            ),
            f"fastslam/{ROBOT}/map?start=-1": b"",
            f"fastslam/{ROBOT}/map?count=abc": b"",
            "fastslam/workers/w0/job": b"\xc1",
        }.items():
            details[key] = refused(query(session, key, payload))
        # Well formed, but for another particle count than the robot's (known association
        # sends no poses, so the count is a field of its own).
        wrong_count = wire.encode(
            "slice_request",
            {
                "seq": 0,
                "min_seq": -1,
                "last_record": -1,
                "particles": PARTICLES + 1,
                "poses": np.zeros((0, 3)),
                "z_ids": np.array([1]),
            },
        )
        # A map query that waits (for a record this run never reaches) holds up no slice query:
        # the refusal of the slices comes while the map query is still waiting for its own.
        waiting = session.get(f"fastslam/{ROBOT}/map?min_seq={10**9}&wait_s=3", timeout=10.0)
        details["slices for another particle count"] = refused(
            query(session, f"fastslam/{ROBOT}/mapper/slices", wrong_count)
        )
        details["map still waiting then"] = waiting.try_recv() is None
        details["the waiting map query"] = refused([r.ok.payload.to_bytes() for r in waiting])
        for params in ("wait_s=nan", "wait_s=11", "wait_s=-1"):
            details[f"map?{params}"] = refused(query(session, f"fastslam/{ROBOT}/map?{params}"))
        assert cloud.wait("robot", 120.0) == 0, cloud.tails()
        plain = {
            "pose": query(session, f"fastslam/{ROBOT}/pose"),
            "map": [
                query(session, f"fastslam/{ROBOT}/map?start={s}&count=3") for s in range(0, 30, 3)
            ],
        }
        sub.undeclare()
        session.close()
        for name in ("tracker", "mapper", "w0"):
            cloud.stop(name)
        yield cloud, out, details, plain
    finally:
        cloud.close()


def test_bad_input_is_rejected_and_changes_nothing(attacked_run):
    cloud, out, details, _ = attacked_run
    assert_same_run(out, onboard(MAX_TIME_S, PARTICLES, SEED, "known"))
    tracker = cloud.log("tracker")
    frame_rejections = re.findall(r"rejected message on fastslam/robot1/frame: (.*)", tracker)
    reasons = "\n".join(frame_rejections)
    for expected in (
        "not msgpack",
        "wire version 1",
        "message type 'pose'",
        "frame.control",
        "'<f4'",
        "dimension is 3, expected 2",
        "NaN or infinite",
        "-0.025",
        "exceeds the limit",
        "repeated",
        "out of order",
    ):
        assert expected in reasons, (expected, reasons)
    # Every rejection counted.
    counts = re.search(r"tracker stopped: .* (\{.*\})", tracker).group(1)
    assert "'rejected:frame': 13" in counts, counts
    assert "'rejected:session': 1" in counts, counts
    for key, detail in details.items():
        assert detail, key
    assert "particle count does not match" in details["slices for another particle count"]
    assert details["map still waiting then"] is True
    assert "map after record 1000000000" in details["the waiting map query"]
    for params in ("wait_s=nan", "wait_s=11", "wait_s=-1"):
        assert "not in [0, 10.0]" in details[f"map?{params}"], params
    mapper = cloud.log("mapper")
    assert "not kept here" in details[f"fastslam/{ROBOT}/mapper/rows"]
    for key in ("mapper/start", "mapper/record", "mapper/slices", "mapper/rows", "map"):
        assert f"rejected message on fastslam/robot1/{key}" in mapper, key
    assert "rejected message on fastslam/workers/w0/job" in cloud.log("w0")
    assert re.search(r"rejected message on fastslam/robot1/pose", cloud.log("robot"))


def decode_array(raw: dict) -> np.ndarray:
    """From docs/wire.md: arrays are {dtype, shape, data} with raw little-endian bytes."""
    return np.frombuffer(raw["data"], dtype=np.dtype(raw["dtype"])).reshape(raw["shape"])


def test_plain_client_gets_pose_and_map(attacked_run):
    _, out, _, plain = attacked_run
    (pose_bytes,) = plain["pose"]
    pose = msgpack.unpackb(pose_bytes)
    assert pose["v"] == 16 and pose["type"] == "pose" and pose["robot"] == ROBOT
    t_s, poses = read_tum(out / "estimate.tum")
    assert pose["seq"] == len(t_s) - 1 and pose["t_s"] == t_s[-1]
    np.testing.assert_allclose(decode_array(pose["mean"])[:2], poses[-1, :2], atol=1e-12)
    assert decode_array(pose["cov"]).shape == (3, 3)
    ids, means, covs = [], [], []
    total = None
    for (page,) in plain["map"]:
        msg = msgpack.unpackb(page)
        assert msg["type"] == "map"
        total = msg["total"]
        ids += list(decode_array(msg["ids"]))
        means += list(decode_array(msg["mean"]))
        covs += list(decode_array(msg["cov"]))
    want_ids, want_means, want_covs = read_map_json(out / "map.json")
    assert total == len(want_ids) and 3 < total <= 30
    np.testing.assert_array_equal(ids, want_ids)
    np.testing.assert_allclose(np.array(means), want_means, atol=1e-12)
    np.testing.assert_allclose(np.array(covs).reshape(-1, 2, 2), want_covs, atol=1e-12)
