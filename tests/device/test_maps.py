"""device.maps: the firmware's attribute table keeps empty slots for the lookups that miss it.

The reference is MicroPython's own growth rule (py/map.c, v1.22 to v1.27): a table of
an instance's attributes starts empty, and an insert into a full one rehashes it to the
next of ``hash_allocation_sizes``. So n attributes added one by one sit in the first
size >= n, and n == size means a full table, which every miss scans whole.
"""

from __future__ import annotations

import pytest

from device.firmware import Firmware
from device.maps import make_room
from tests.support.device_scenario import Hw

# py/map.c's hash_allocation_sizes, copied here as the independent reference
MAP_C_SIZES = (0, 2, 4, 6, 8, 10, 12, 17, 23, 29, 37, 47, 59, 73, 97, 127, 167, 223, 293, 389)


def slots_for(n: int) -> int:
    """The slots MicroPython gives n attributes added one at a time (py/map.c's rule)."""
    return next(s for s in MAP_C_SIZES if s >= n)


class Bag:
    pass


def bag(n: int) -> Bag:
    b = Bag()
    for i in range(n):
        setattr(b, f"a{i}", i)
    return b


@pytest.mark.parametrize("n", range(1, 300))
def test_a_nearly_full_table_is_grown_once_and_no_more(n):
    b = bag(n)
    added = make_room(b)
    m = len(b.__dict__)
    assert m == n + added
    size = slots_for(m)
    if slots_for(n) < 17:  # a small table is left as it is
        assert added == 0
        return
    assert m * 100 <= size * 85, (n, m, size)  # room for the misses
    # never past one growth: a table that had room is left alone, a full one gets the
    # fewest attributes that make it grow
    if n * 100 <= slots_for(n) * 85:
        assert added == 0
    else:
        assert m == slots_for(n) + 1


def test_the_firmware_leaves_room_in_its_table():
    fw = Firmware(Hw(), lambda b: None, b"ABCDEFGH", 1)
    n = len(fw.__dict__)
    assert n * 100 <= slots_for(n) * 85, (n, slots_for(n))
    # and without make_room it would not have (the reason it is there)
    own = [k for k in fw.__dict__ if not k.startswith("_room")]
    assert len(own) * 100 > slots_for(len(own)) * 85 or not (n - len(own))
