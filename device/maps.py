"""Room in an object's attribute map, for MicroPython's lookups that miss it.

MicroPython keeps an instance's attributes in an open-addressing hash table that
grows only when it is full (``py/map.c``: ``mp_map_lookup`` rehashes to the next of
``hash_allocation_sizes`` when it finds no empty slot). A lookup that misses the
instance -- every ``self.method()``, every class constant read through ``self`` --
probes slot by slot until it meets an empty one, so a table filled to the brim makes
each of them scan most of it. On the RP2040 (``bench/bench_rp2040.py``'s chip) a getattr
of a method on the firmware's 92 attributes in 97 slots took 35 us, and 21 us once 98
attributes had grown the table to 127 slots.

    make_room(self)    # last in __init__: pads with _room0, _room1, ... when needed

(A module's globals are such a table too, but a hit there is served by MicroPython's
map lookup cache, and padding them measured no better.)
"""

# py/map.c's hash_allocation_sizes (MicroPython v1.22): the slots a table grows through.
SIZES = (0, 2, 4, 6, 8, 10, 12, 17, 23, 29, 37, 47, 59, 73, 97, 127, 167, 223, 293, 389, 521)
# Above this share of its slots, a table is padded past its next growth. After one
# growth the share is 0.76 to 0.82, so this never pads twice in a row.
FULL_PERCENT = 85
# Below this many slots a table is left as it is: a miss scans a dozen slots at most.
SMALL = 17


def slots(n):
    """The table size holding ``n`` attributes added one by one (0 past the sizes known)."""
    for size in SIZES:
        if size >= n:
            return size
    return 0


def make_room(obj):
    """Pad ``obj``'s attributes past its table's next growth if they fill it; how many added."""
    n = len(obj.__dict__)  # (read again below: MicroPython's __dict__ is a snapshot)
    size = slots(n)
    if size < SMALL or n * 100 <= size * FULL_PERCENT:
        return 0
    k = 0
    while n <= size:
        setattr(obj, "_room%d" % k, None)
        k += 1
        n = len(obj.__dict__)
    return k
