import time

import msgpack
import numpy as np
import zenoh

ROUTER, ROBOT = "tcp/127.0.0.1:7447", "robot1"


def decode(payload, expected):
    msg = msgpack.unpackb(payload.to_bytes(), raw=False)
    if msg.get("v") != 16:
        raise ValueError(f"wire version {msg.get('v')}")
    if msg["type"] == "ack":  # a refusal: {"ok": False, "detail": "..."}
        raise RuntimeError(msg["detail"])
    assert msg["type"] == expected, msg["type"]
    return msg


def array(field):
    """{dtype, shape, data} -> numpy array (little-endian, C order)."""
    return np.frombuffer(field["data"], dtype=field["dtype"]).reshape(field["shape"])


def on_pose(sample):  # runs on a Zenoh thread: keep it short
    pose = decode(sample.payload, "pose")
    x, y, heading = array(pose["mean"])
    print(f"frame {pose['seq']}: x {x:.2f} y {y:.2f} heading {heading:.3f}")


def get_map(session, robot):
    """Every landmark, page by page (at most 10,000 a reply)."""
    ids, means, covs, start, total = [], [], [], 0, None
    while total is None or start < total:
        selector = f"fastslam/{robot}/map?start={start}"
        answers = [r.ok for r in session.get(selector, timeout=15.0) if r.ok is not None]
        if not answers:
            raise RuntimeError("no mapper answered")
        page = decode(answers[0].payload, "map")
        total = page["total"]
        ids.append(array(page["ids"]))
        means.append(array(page["mean"]))
        covs.append(array(page["cov"]))
        start += len(ids[-1])
        if len(ids[-1]) == 0:
            break
    return np.concatenate(ids), np.concatenate(means), np.concatenate(covs)


conf = zenoh.Config.from_json5(f'{{mode: "client", connect: {{endpoints: ["{ROUTER}"]}}}}')
session = zenoh.open(conf)
subscriber = session.declare_subscriber(f"fastslam/{ROBOT}/pose", on_pose)
time.sleep(5.0)  # watch the poses for a while
ids, means, covs = get_map(session, ROBOT)
print(f"{len(ids)} landmarks; first {ids[:1]} at {means[:1]}")
session.close()
