"""A ROS 2 robot through the adapter (issue 15), as real processes on a real router: the
replaying ROS 2 robot (rmw_zenoh's keys, tokens, attachments and CDR) gets the poses and
map of the onboard run; every sample the adapter publishes decodes and carries rmw_zenoh's
attachment; bad ROS input is rejected, counted and logged, and the run goes on."""

import struct
import time

import pytest

from fastslam.ros2.frames import odometry_message
from fastslam.ros2.rmw import Attachment
from fastslam.ros2.types import (
    MARKER_ARRAY,
    ODOMETRY,
    POSE_WITH_COVARIANCE_STAMPED,
    RosTypes,
    dds_type,
)
from tests.cloud_harness import SCENARIO, Cloud, assert_same_run, onboard, wait_until

MAX_TIME_S = 15.0
PARTICLES = 30
SEED = 3


@pytest.fixture
def cloud(tmp_path):
    c = Cloud(tmp_path / "logs")
    c.router()
    c.service("mapper", "cloud_mapper")
    c.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", SEED)
    c.worker("w0")
    yield c
    c.close()


def ros_key(types, topic, typename):
    return f"0/{topic.strip('/')}/{dds_type(typename)}/{types.type_hash(typename)}"


def test_ros2_robot_through_the_adapter_equals_onboard(cloud, tmp_path):
    types = RosTypes.load()
    seen: dict[str, list] = {"pose": [], "map": []}
    spy = cloud.client()
    for tag, topic, typename in (
        ("pose", "/robot1/fastslam/pose", POSE_WITH_COVARIANCE_STAMPED),
        ("map", "/robot1/fastslam/map", MARKER_ARRAY),
    ):
        spy.declare_subscriber(
            ros_key(types, topic, typename),
            lambda s, tag=tag: seen[tag].append((s.payload.to_bytes(), s.attachment.to_bytes())),
        )
    try:
        cloud.service("adapter", "ros2_adapter", "--scenario", SCENARIO, "--seed", SEED)
        cloud.wait_log("adapter", "listening on")
        cloud.service(
            "rosrobot", "ros2_adapter.robot", "--scenario", SCENARIO, "--seed", SEED,
            "--max-time-s", MAX_TIME_S, "--out", tmp_path / "out",
        )  # fmt: skip
        assert cloud.wait("rosrobot", 180.0) == 0, cloud.tails()
        frames = int(MAX_TIME_S / 0.025)
        wait_until(lambda: len(seen["pose"]) >= frames, 10.0, "every pose at the spy")
    finally:
        spy.close()
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))
    # Every sample the adapter published decodes, with rmw_zenoh's attachment, sequence
    # numbers from 1 without gaps, timestamps in ns of now.
    for tag, typename in (("pose", POSE_WITH_COVARIANCE_STAMPED), ("map", MARKER_ARRAY)):
        atts = [Attachment.unpack(att) for _, att in seen[tag]]
        assert [a.seq for a in atts] == list(range(1, len(atts) + 1)), tag
        assert all(abs(a.timestamp_ns - time.time_ns()) < 600e9 for a in atts)
        assert len({a.gid for a in atts}) == 1
        for payload, _ in seen[tag]:
            types.decode(payload, typename)
    assert len(seen["pose"]) == frames and seen["map"]


def test_bad_ros_input_is_rejected_and_the_run_goes_on(cloud, tmp_path):
    types = RosTypes.load()
    cloud.service("adapter", "ros2_adapter", "--scenario", SCENARIO, "--seed", SEED)
    cloud.wait_log("adapter", "listening on")
    key = ros_key(types, "/robot1/odom", ODOMETRY)
    good = types.encode(odometry_message(types, 5_000_000, [1.0, 0.0]), ODOMETRY)
    att = Attachment(1, time.time_ns(), bytes(16)).pack()
    bad = [
        (good, None, "no attachment"),
        (good, att[:20], "attachment of 20 bytes"),
        (good[:-7], att, "Odometry"),
        (types.encode(odometry_message(types, 6_000_000, [float("nan"), 0.0]), ODOMETRY), att,
         "not finite"),
    ]  # fmt: skip
    session = cloud.client()
    try:
        pub = session.declare_publisher(key)
        for payload, attachment, _ in bad:
            if attachment is None:
                pub.put(payload)
            else:
                pub.put(payload, attachment=attachment)
        pub.put(good, attachment=att)  # the first good odometry starts the run
        old = types.encode(odometry_message(types, 4_000_000, [1.0, 0.0]), ODOMETRY)
        pub.put(old, attachment=Attachment(2, time.time_ns(), bytes(16)).pack())
        for _, _, match in bad:
            cloud.wait_log("adapter", rf"rejected message on {key}: .*{match}")
        cloud.wait_log("adapter", rf"rejected message on {key}: .*not after the previous")
    finally:
        session.close()
    assert cloud.procs["adapter"].poll() is None  # still running
    cloud.stop("adapter")
    assert "rejected" in cloud.log("adapter")


def test_adapter_tokens_show_it_in_the_ros_graph(cloud):
    types = RosTypes.load()
    cloud.service("adapter", "ros2_adapter", "--scenario", SCENARIO, "--namespace", "/r7")
    cloud.wait_log("adapter", "listening on")
    session = cloud.client()
    try:
        tokens = [
            str(r.ok.key_expr)
            for r in session.liveliness().get("@ros2_lv/0/**", timeout=2.0)
            if r.ok is not None
        ]
    finally:
        session.close()
    kinds = sorted(t.split("/")[5] for t in tokens)
    assert kinds == ["MP", "MP", "MS", "MS", "NN"], tokens
    node = next(t for t in tokens if "/NN/" in t)
    assert node.endswith("/NN/%/%r7/fastslam_cloud")
    odom = next(t for t in tokens if "/MS/" in t and "%odom" in t)
    assert odom.endswith(f"/%r7%odom/{dds_type(ODOMETRY)}/{types.type_hash(ODOMETRY)}/::,10:,:,:,,")
    pose = next(t for t in tokens if "/MP/" in t and "%pose" in t)
    assert pose.split("/")[-1] == ":1:,1:,:,:,,"  # transient local, depth 1
    assert struct.calcsize("<qqB") + 16 == 33


def test_description_from_fastslam_robot_gives_the_same_robot(tmp_path):
    import json
    import subprocess
    import sys

    from fastslam.sources.scenario import load_scenario
    from fastslam.sources.simulator import simulate
    from ros2_adapter.__main__ import description_model

    out = subprocess.run(
        [sys.executable, "-m", "robot_agent", "--scenario", str(SCENARIO), "--print-description"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = tmp_path / "robot.json"
    path.write_text(out)
    want = simulate(load_scenario(SCENARIO), 0, max_time_s=1.0).robot
    assert description_model(path) == want
    broken = json.loads(out)
    del broken["wheelbase_m"]
    path.write_text(json.dumps(broken))
    with pytest.raises(ValueError, match="wheelbase_m"):
        description_model(path)
    path.write_text(json.dumps({**json.loads(out), "range_std_m": -1.0}))
    with pytest.raises(ValueError, match="range_std_m"):
        description_model(path)
