"""Tests for fastslam.net.keys: the key expressions and the names that go into them."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fastslam.net import keys

ROBOT_KEYS = {
    keys.session: ("fastslam/r1/session", keys.ALL_SESSIONS),
    keys.frame: ("fastslam/r1/frame", keys.ALL_FRAMES),
    keys.pose: ("fastslam/r1/pose", keys.ALL_POSES),
    keys.map_: ("fastslam/r1/map", keys.ALL_MAPS),
    keys.mapper_start: ("fastslam/r1/mapper/start", keys.ALL_MAPPER_STARTS),
    keys.mapper_record: ("fastslam/r1/mapper/record", keys.ALL_MAPPER_RECORDS),
    keys.mapper_slices: ("fastslam/r1/mapper/slices", keys.ALL_MAPPER_SLICES),
    keys.site_merge: ("fastslam/r1/site", keys.ALL_SITE_MERGES),
}
BAD_NAMES = [
    "",
    "x" * 65,
    "a/b",
    "/",
    "r1/",
    "*",
    "**",
    "r*",
    "r$",
    "r?",
    "r#",
    "a b",
    "r1\n",
    "\nr1",
    "r\t1",
    "é",
    "r.1",
    "r:1",
    None,
    5,
    b"r1",
]


def _matches(wildcard: str, key: str) -> bool:
    """Zenoh's single-chunk `*`: same number of chunks, each equal or `*`."""
    w, k = wildcard.split("/"), key.split("/")
    return len(w) == len(k) and all(a in ("*", b) for a, b in zip(w, k, strict=True))


@pytest.mark.parametrize("builder", list(ROBOT_KEYS), ids=lambda f: f.__name__)
def test_robot_keys(builder):
    key, wildcard = ROBOT_KEYS[builder]
    assert builder("r1") == key
    assert _matches(wildcard, key)
    assert keys.robot_of(key) == "r1"
    # A key of another kind does not match this wildcard.
    others = [k for b, (k, _) in ROBOT_KEYS.items() if b is not builder]
    assert not any(_matches(wildcard, k) for k in others)


def test_worker_and_service_keys():
    assert keys.worker_token("w-1") == "fastslam/workers/w-1"
    assert keys.worker_job("w-1") == "fastslam/workers/w-1/job"
    assert keys.service_token("tracker", "t_0") == "fastslam/services/tracker/t_0"
    assert _matches(keys.ALL_WORKERS, keys.worker_token("w-1"))
    assert not _matches(keys.ALL_WORKERS, keys.worker_job("w-1"))
    assert keys.worker_of(keys.worker_token("w-1")) == "w-1"
    assert keys.worker_of(keys.worker_job("w-1")) == "w-1"


def test_reserved_names_keep_key_spaces_apart():
    # The reserved names keep worker and service keys apart from robot keys: a robot key
    # never parses as a worker key and vice versa.
    with pytest.raises(ValueError, match="reserved"):
        keys.robot_of(keys.worker_job("w1"))
    with pytest.raises(ValueError, match="reserved"):
        keys.robot_of(keys.service_token("mapper", "m1"))
    with pytest.raises(ValueError, match="not a worker key"):
        keys.worker_of(keys.frame("r1"))


@pytest.mark.parametrize("name", ["a", "Z", "0", "-", "_", "R2-D2_x", "x" * 64, "Workers"])
def test_check_name_accepts(name):
    assert keys.check_name(name) == name
    assert keys.frame(name) == f"fastslam/{name}/frame"


@pytest.mark.parametrize("name", BAD_NAMES, ids=repr)
def test_check_name_rejects(name):
    with pytest.raises(ValueError, match=r"robot id must be 1-64 characters"):
        keys.check_name(name)
    with pytest.raises(ValueError, match=r"worker id must be"):
        keys.check_name(name, "worker id")
    with pytest.raises(ValueError):
        keys.frame(name)
    with pytest.raises(ValueError):
        keys.worker_job(name)
    with pytest.raises(ValueError):
        keys.service_token("tracker", name)


@pytest.mark.parametrize("name", sorted(keys.RESERVED_NAMES))
def test_reserved_robot_names(name):
    with pytest.raises(ValueError, match=rf"robot id '{name}' is reserved"):
        keys.check_name(name)
    for builder in ROBOT_KEYS:
        with pytest.raises(ValueError, match="reserved"):
            builder(name)


@pytest.mark.parametrize(
    "key",
    [
        "fastslam/r1",
        "fastslam",
        "",
        "other/r1/frame",
        "Fastslam/r1/frame",
        "fastslam//frame",
        "fastslam/*/frame",
        "fastslam/**/frame",
        "fastslam/r 1/frame",
        "fastslam/workers/w1",
        "fastslam/services/tracker/t1",
        "/fastslam/r1/frame",
    ],
)
def test_robot_of_rejects(key):
    with pytest.raises(ValueError):
        keys.robot_of(key)


@pytest.mark.parametrize(
    "key",
    [
        "fastslam/workers",
        "fastslam/workers/",
        "fastslam/workers/*",
        "fastslam/workers/**",
        "fastslam/workers/a b/job",
        "fastslam/r1/frame",
        "other/workers/w1",
        "fastslam/worker/w1",
        "",
    ],
)
def test_worker_of_rejects(key):
    with pytest.raises(ValueError):
        keys.worker_of(key)


def test_parsers_accept_zenoh_key_objects():
    class KeyExpr:  # what a zenoh sample's key_expr looks like: str() gives the key
        def __str__(self) -> str:
            return "fastslam/r7/mapper/record"

    assert keys.robot_of(KeyExpr()) == "r7"


names = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True).filter(
    lambda s: s not in keys.RESERVED_NAMES
)


@settings(max_examples=300, derandomize=True, database=None, deadline=None)
@given(names, st.sampled_from(list(ROBOT_KEYS)))
def test_robot_keys_parse_back(name, builder):
    assert keys.robot_of(builder(name)) == name
    assert keys.worker_of(keys.worker_job(name)) == name


@settings(max_examples=300, derandomize=True, database=None, deadline=None)
@given(st.text(max_size=70))
def test_check_name_is_exactly_the_documented_set(text):
    ok = (
        1 <= len(text) <= 64
        and all(c.isascii() and (c.isalnum() or c in "_-") for c in text)
        and text not in keys.RESERVED_NAMES
    )
    if ok:
        assert keys.check_name(text) == text
    else:
        with pytest.raises(ValueError):
            keys.check_name(text)


def test_site_keys():
    import zenoh

    assert keys.site_map("yard") == "fastslam/sites/yard/map"
    assert keys.site_delete("yard") == "fastslam/sites/yard/delete"
    assert keys.site_of("fastslam/sites/yard/map") == "yard"
    for key in ("fastslam/sites/*/map", "fastslam/yard/map", "fastslam/sites"):
        with pytest.raises(ValueError):
            keys.site_of(key)
    with pytest.raises(ValueError, match="reserved"):
        keys.map_("sites")  # no robot's keys can meet the sites'
    for name in BAD_NAMES:
        with pytest.raises(ValueError):
            keys.site_map(name)
    sites = zenoh.KeyExpr(keys.ALL_SITE_MAPS)
    assert sites.intersects(zenoh.KeyExpr(keys.site_map("yard")))
    for robot_wide in (keys.ALL_MAPS, keys.ALL_SITE_MERGES, keys.ALL_MAPPER_STARTS):
        assert not sites.intersects(zenoh.KeyExpr(robot_wide))
