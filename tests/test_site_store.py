"""The mapper's site store (cloud_mapper.sites): a site's file holds every version merged, is
written whole or not at all, and one that does not read back is refused and left as it is."""

import os

import numpy as np
import pytest

from cloud_mapper.sites import SiteError, SiteStore, decode_site, encode_site
from fastslam.core.site import MergeConfig, merge


def run_map(ids, offset=0.0, std=0.2):
    ids = np.asarray(ids, dtype=np.int64)
    means = np.stack([ids * 3.0 + offset, np.sin(ids) + offset], axis=1)
    covs = np.broadcast_to(std**2 * np.eye(2), (len(ids), 2, 2)).copy()
    return ids, means, covs


def merged_twice(store: SiteStore, name="yard"):
    site = store.open(name, "known")
    cfg = MergeConfig()
    v1, _ = merge(site.current, *run_map([1, 2, 3]), site.current, cfg)
    store.commit(name, v1)
    start = store.version(name, 1)
    v2, _ = merge(store.get(name).current, *run_map([2, 3, 4], 0.1, 0.1), start, cfg)
    store.commit(name, v2)
    return v1, v2


def assert_same_map(a, b):
    assert a.version == b.version and a.next_id == b.next_id
    for k in ("ids", "means", "covs", "existence", "seen"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def test_versions_are_kept_and_survive_a_new_store(tmp_path):
    store = SiteStore(tmp_path)
    v1, v2 = merged_twice(store)
    again = SiteStore(tmp_path)  # a mapper started again on the same directory
    site = again.get("yard")
    assert sorted(site.versions) == [0, 1, 2] and site.association == "known"
    assert len(site.versions[0]) == 0
    assert_same_map(site.versions[1], v1)
    assert_same_map(site.current, v2)
    np.testing.assert_array_equal(site.current.ids, [1, 2, 3, 4])
    assert again.names() == ["yard"]
    assert list(tmp_path.iterdir()) == [tmp_path / "yard.site"]  # no temporary left over


def test_a_commit_must_follow_the_current_version(tmp_path):
    store = SiteStore(tmp_path)
    v1, _ = merged_twice(store)
    with pytest.raises(SiteError, match="version 1 after 2"):
        store.commit("yard", v1)
    assert store.get("yard").current.version == 2


def test_the_other_association_is_refused(tmp_path):
    store = SiteStore(tmp_path)
    store.open("yard", "known")
    with pytest.raises(SiteError, match="known association, the session with unknown"):
        store.open("yard", "unknown")


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (lambda b: b[: len(b) // 2], "not a site file"),
        (lambda b: b[:-9] + bytes([b[-9] ^ 1]) + b[-8:], "SHA-256 does not match"),
        (lambda b: b"{}", "not a site file"),
    ],
)
def test_a_corrupt_file_is_refused_and_left_as_it_is(tmp_path, damage, reason):
    merged_twice(SiteStore(tmp_path))
    path = tmp_path / "yard.site"
    path.write_bytes(damage(path.read_bytes()))
    before = path.read_bytes()
    store = SiteStore(tmp_path)
    for attempt in (lambda: store.get("yard"), lambda: store.open("yard", "known")):
        with pytest.raises(SiteError, match=f"site 'yard': .*yard.site is corrupt: .*{reason}"):
            attempt()
    with pytest.raises(SiteError, match="corrupt"):
        store.commit("yard", merged_twice(SiteStore(tmp_path / "other"))[0])
    assert path.read_bytes() == before  # nothing written over it
    assert store.names() == ["yard"]
    assert store.delete("yard") and not path.exists()  # what an operator does with it
    assert store.get("yard") is None


def test_a_failed_write_leaves_the_version_before(tmp_path, monkeypatch):
    store = SiteStore(tmp_path)
    merged_twice(store)
    before = (tmp_path / "yard.site").read_bytes()
    site = store.get("yard")
    v3, _ = merge(site.current, *run_map([5]), site.current, MergeConfig())

    def no_space(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", no_space)
    with pytest.raises(OSError, match="No space"):
        store.commit("yard", v3)
    monkeypatch.undo()
    assert (tmp_path / "yard.site").read_bytes() == before
    assert store.get("yard").current.version == 2  # in memory too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["yard.site"]


def test_the_file_round_trips_bit_for_bit(tmp_path):
    store = SiteStore(tmp_path)
    merged_twice(store)
    site = store.get("yard")
    again = decode_site(encode_site(site), "yard")
    for v in site.versions:
        assert_same_map(again.versions[v], site.versions[v])
    with pytest.raises(SiteError, match="holds site 'yard'"):
        decode_site(encode_site(site), "other")


def test_in_memory_without_a_directory():
    store = SiteStore(None)
    merged_twice(store)
    assert store.names() == ["yard"] and store.get("yard").current.version == 2
    assert store.delete("yard") and store.names() == []


def test_a_store_sharing_the_directory_reads_what_another_wrote_since(tmp_path):
    """Two mappers on one --state-dir, the site moving from one to the other and back: each
    reads the versions the other wrote meanwhile, and sees a site the other deleted gone."""
    a, b = SiteStore(tmp_path), SiteStore(tmp_path)
    site = a.open("yard", "known")
    assert b.get("yard").current.version == 0  # b has it cached now
    v1, _ = merge(site.current, *run_map([1, 2, 3]), site.current, MergeConfig())
    with a.writing("yard"):
        a.commit("yard", v1)
    assert sorted(b.get("yard").versions) == [0, 1]
    assert_same_map(b.version("yard", 1), v1)
    with b.writing("yard"):
        b.delete("yard")
    assert a.get("yard") is None and a.names() == []
