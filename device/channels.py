"""Joint commands -> pump and vent duties, per the CONFIG's channel map.

A channel is one pump and one vent valve on the same chamber. Duties are in
0.01 % units (10000 = 100 %); a vent value is how far its valve is open.

- single actuator: u > 0 inflates its channel, u < 0 vents it, u = 0 holds.
- bidirectional (two chambers working against each other): u > 0 inflates
  channel a and vents channel b fully; u < 0 the reverse. The two channels
  are never inflated at once, whatever the command.
- an unused channel is kept safe: pump off, vent open.

    m = ChannelMap()
    m.configure(kinds, chan_a, chan_b, max_duty)
    m.apply(u, 0b11, pump, vent)      # fills the caller's preallocated lists
"""

from protocol import codec

# From the table, once at import (plain globals in the tick, like const() names).
FULL = codec.wire_limits(codec.field("TELEMETRY", "vent"))[1]  # 100 % in 0.01 % units
NONE = codec.ACTUATOR_KINDS["NONE"]
SINGLE = codec.ACTUATOR_KINDS["SINGLE"]
BIDIRECTIONAL = codec.ACTUATOR_KINDS["BIDIRECTIONAL"]
NO_CHANNEL = codec.NO_CHANNEL


def safe(pump, vent):
    """The safe state: every pump off, every vent open."""
    for ch in range(len(pump)):
        pump[ch] = 0
        vent[ch] = FULL


class ChannelMap:
    def __init__(self, n_joints=2, n_channels=4):
        self.kind = [NONE] * n_joints
        self.a = [NO_CHANNEL] * n_joints
        self.b = [NO_CHANNEL] * n_joints
        self.max_duty = [0] * n_channels

    def configure(self, kind, a, b, max_duty):
        for j in range(len(self.kind)):
            self.kind[j] = kind[j]
            self.a[j] = a[j]
            self.b[j] = b[j]
        for ch in range(len(self.max_duty)):
            self.max_duty[ch] = max_duty[ch]

    def apply(self, u, mask, pump, vent):
        """Write duties for joint commands ``u`` into ``pump``/``vent``; allocates nothing.

        Joints whose bit is clear in ``mask`` (not armed) are left safe.
        """
        safe(pump, vent)
        for j in range(len(self.kind)):
            kind = self.kind[j]
            if kind == NONE or not (mask >> j) & 1:
                continue
            uj = u[j]
            a = self.a[j]
            if kind == SINGLE:
                if uj > 0:
                    pump[a] = uj if uj < self.max_duty[a] else self.max_duty[a]
                    vent[a] = 0
                elif uj < 0:
                    vent[a] = -uj if -uj < FULL else FULL
                else:
                    vent[a] = 0  # hold
                continue
            b = self.b[j]
            if uj < 0:
                b = a
                a = self.b[j]
                uj = -uj
            if uj > 0:
                pump[a] = uj if uj < self.max_duty[a] else self.max_duty[a]
                vent[a] = 0
                vent[b] = FULL  # the opposing chamber vents, its pump stays off
            else:
                vent[a] = 0
                vent[b] = 0

    def relieve(self, j, v, pump, vent):
        """Bidirectional joint ``j``, pumps off: v's side vents by |v|, the other fully."""
        a = self.a[j]
        b = self.b[j]
        if v < 0:
            a = b
            b = self.a[j]
            v = -v
        pump[a] = 0
        pump[b] = 0
        vent[a] = v if v < FULL else FULL
        vent[b] = FULL

    def check(self, n_channels=4):
        """Return (joint, field, channel) of the first channel used twice or missing, or None."""
        used = [False] * n_channels
        for j in range(len(self.kind)):
            kind = self.kind[j]
            if kind == NONE:
                continue
            for field in ("act_a", "act_b") if kind == BIDIRECTIONAL else ("act_a",):
                ch = self.a[j] if field == "act_a" else self.b[j]
                if ch >= n_channels or used[ch]:
                    return j, field, ch
                used[ch] = True
        return None
