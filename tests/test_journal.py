"""fastslam.net.journal: entries read back in order; a torn last entry (a writer killed inside
`write`) is dropped and cut off, but only when repairing; damage is an error. And
fastslam.net.membership's rendezvous hash: an instance leaving moves only its own robots."""

import msgpack
import pytest

from fastslam.net.journal import Journal, JournalError, read
from fastslam.net.membership import owner


def written(path, entries):
    journal = Journal(path)
    for e in entries:
        journal.append(e)
    journal.close()
    return path.read_bytes()


def test_entries_read_back_in_order_and_appending_continues(tmp_path):
    path = tmp_path / "d" / "r.journal"
    written(path, [{"hello": b"h"}, {"seq": 0, "record": None}])
    journal = Journal(path)
    journal.append({"seq": 1, "record": b"x" * 100_000})
    journal.close()
    assert [e.get("seq") for e in read(path)] == [None, 0, 1]
    assert Journal(path, fresh=True) and read(path) == []  # a new session starts it again


@pytest.mark.parametrize("cut", [1, 7, 60])
def test_torn_tail_is_dropped_and_cut_off_only_when_repairing(tmp_path, cut):
    path = tmp_path / "r.journal"
    whole = written(path, [{"seq": 0}, {"seq": 1}])
    torn = msgpack.packb({"seq": 2, "pose": b"p" * 100})[:cut]
    path.write_bytes(whole + torn)
    assert read(path, repair=False) == [{"seq": 0}, {"seq": 1}]
    assert path.read_bytes() == whole + torn  # a reader beside a writer leaves it
    assert read(path) == [{"seq": 0}, {"seq": 1}]
    assert path.read_bytes() == whole
    journal = Journal(path)
    journal.append({"seq": 2})
    journal.close()
    assert [e["seq"] for e in read(path)] == [0, 1, 2]


def test_damage_is_an_error_not_a_torn_tail(tmp_path):
    path = tmp_path / "r.journal"
    whole = written(path, [{"seq": 0}])
    path.write_bytes(whole + msgpack.packb([1, 2]) + msgpack.packb({"seq": 1}))
    with pytest.raises(JournalError, match="entry 1 is not a map"):
        read(path)
    path.write_bytes(whole + b"\xc1" + msgpack.packb({"seq": 1}))  # 0xc1: never used
    with pytest.raises(JournalError, match="entry 1 does not decode"):
        read(path)


def test_rendezvous_hash_moves_only_the_robots_of_the_instance_that_left():
    robots = [f"robot{i}" for i in range(400)]
    before = {r: owner(["a", "b", "c", "d"], r) for r in robots}
    after = {r: owner(["a", "b", "d"], r) for r in robots}
    moved = {r for r in robots if before[r] != after[r]}
    assert moved == {r for r in robots if before[r] == "c"}
    counts = {i: sum(o == i for o in before.values()) for i in "abcd"}
    assert all(60 <= n <= 140 for n in counts.values()), counts  # about a quarter each
    assert owner([], "robot1") is None
