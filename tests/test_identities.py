"""Known association's identity table (fastslam.core.identities) against a dict."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fastslam.core.identities import IdTable


@settings(max_examples=50, deadline=None)
@given(
    first=st.lists(st.integers(0, 10**12), unique=True, max_size=50),
    batches=st.lists(st.lists(st.integers(0, 5000), max_size=40), max_size=30),
)
def test_lookups_and_extensions_agree_with_a_dict(first, batches):
    table = IdTable.of(np.array(first, dtype=np.int64))
    model = {ident: slot for slot, ident in enumerate(first)}
    history = [(table, dict(model))]
    for batch in batches:
        new = [i for i in dict.fromkeys(batch) if i not in model]
        table = table.extend(np.array(new, dtype=np.int64))
        for ident in new:
            model[ident] = len(model)
        history.append((table, dict(model)))
    probe = np.array([*model, -1, -7, 10**13, 4999, 0], dtype=np.int64)
    for t, m in history:  # every table stays as it was when made
        assert t.size == len(m)
        np.testing.assert_array_equal(t.lookup(probe), [m.get(int(i), -1) for i in probe])
        ids = t.ids_of_slots()
        assert [int(ids[s]) for s in m.values()] == list(m)
        # assign: the slot of each identity taken, new ones numbered on in order.
        take = np.arange(probe.size) % 3 != 1
        want, fresh = [], []
        for ident, taken in zip(probe.tolist(), take.tolist(), strict=True):
            if not taken:
                want.append(-1)
            elif ident in m:
                want.append(m[ident])
            else:
                want.append(t.size + len(fresh))
                fresh.append(ident)
        slots, new_ids = t.assign(probe, take)
        assert slots.tolist() == want
        assert new_ids.tolist() == fresh


def test_many_extensions_merge_the_tail_and_stay_right():
    table = IdTable.of(np.arange(0, 20_000, 2))
    for k in range(300):  # 300 x 20 new identities: the tail merges several times
        table = table.extend(np.arange(100_001 + 40 * k, 100_001 + 40 * k + 40, 2))
    assert table.size == 10_000 + 6_000
    assert table.lookup(np.array([0, 2, 19_998, 100_001, 100_003, 1]))[:5].tolist() == [
        0,
        1,
        9_999,
        10_000,
        10_001,
    ]
    assert table.lookup(np.array([1]))[0] == -1


def test_bad_identities_are_refused():
    with pytest.raises(ValueError, match="unique"):
        IdTable.of(np.array([3, 3]))
    with pytest.raises(ValueError, match=">= 0"):
        IdTable.of(np.array([-1]))
    table = IdTable.of(np.array([5, 6]))
    with pytest.raises(ValueError, match="new and unique"):
        table.extend(np.array([6]))
    with pytest.raises(ValueError, match="new and unique"):
        table.extend(np.array([7, 7]))
    assert table.size == 2
