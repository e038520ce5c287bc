"""The STREAMING tick's control laws in ``@micropython.viper``: native code over one array.

Plain Python costs about 1 us per bytecode on the RP2040: the control part of a tick
through the classes (``PD.step``, ``Improved.step``, ``ChannelMap.apply``,
``PressureEstimate.update``) takes 0.7 to 1.1 ms of the 10 ms period on the emulated
chip, and ``control`` with ``update_pressure`` 71 us (both joints on the PD) to 88 us
(both IMPROVED) from the ``.mpy``, 74 to 92 us where the board compiles the ``.py``. They
do the same work, integer for integer, over one preallocated ``array('i')`` ``S`` that
``build`` fills from the configured objects at CONFIG time: per joint the state of its
``device.pd.PD``, of its ``device.control.Improved`` (the setpoint ring at the tail of
``S``), its law and its channels; per channel the pump limit, the pressure estimate and
its coefficients. Imported only through ``device.kernel``, which says whether it
compiled (the WebAssembly port has no native emitter; CPython has no ``micropython``).

The reference is the classes: each section repeats its method's operations in the same
order, so every result is the same bit for bit (``tests/device/test_kernel.py`` compares them
under CPython, every intermediate checked against 32 bits, and on the emulated RP2040).
Viper ints are 32-bit words that wrap where a MicroPython int would grow; the classes
keep their values within small ints (2**30) but one, Improved's derivative filter
product, which reaches 1.92 * 2**30 for full-range swings with no filter and no error
clip: a long int there, and still a word here. ``//`` is a helper call (the Cortex-M0+
has no divide instruction): used only where the classes divide. Nothing is bounds-checked
at tick time: ``build`` refuses a channel outside NC, and the arrays passed in must be
``array('i')`` of NJ or NC words as below.

Where the board compiles this file itself (``softwear flash`` without ``--mpy``), no
branch of a viper function may reach past 2 KB: MicroPython v1.23's Thumb emitter for
the Cortex-M0+ (ARMv6-M) has only the 16-bit ``B`` (+-2 KB) for a jump, a loop or an
``if`` around more code than that raises ``NotImplementedError: native method too big``
at import (``py/asmthumb.c``, ``asm_thumb_b_label``; long jumps came in v1.26, so the
mpy-cross 1.29 that makes the ``.mpy`` never hits it). One loop over the joints with
both laws in it is 7 KB of code and branches 5.5 KB, so ``control`` runs each law in
parts, each part its own loop over the joints of that law (the largest 1.8 KB):
no viper-to-viper call, which would cost some 6 to 10 us each on the chip.

    from device import kernel
    S = kernel.build(fw.pd, fw.ctl, fw.ctl_kind, fw.map, fw.pest)   # at CONFIG
    kernel.reset(S, j, sp[j], meas[j])                              # ARMED -> STREAMING
    kernel.control(S, sp, meas, ff, armed, u, err, pump, vent)      # each tick
    kernel.update_pressure(S, pump, vent)                           # after the write
    kernel.pressure(S, ch)                                          # pest.p[ch]
"""

from array import array

import micropython
from micropython import const

from device import channels, pd
from device import control as improved  # (control is the tick's name here)
from protocol import codec, table

# The table's sizes and meanings, as literals the viper code inlines (build checks them).
_NJ = const(2)
_NC = const(4)
_FULL = const(10000)  # 100 % in 0.01 % units: pd.U_MAX, control.FULL, channels.FULL
_NONE = const(0)
_SINGLE = const(1)
_IMPROVED = const(1)
_FILL = const(0)
_RELIEVE = const(1)
# device/pd.py's fixed point
_LIMIT = const(262144)
_BOUND = const(0x10000000)

# One joint's words, at j * _JW. PD:
_KP_Q = const(0)
_KD_Q = const(1)
_KP_LIM = const(2)
_KD_LIM = const(3)
_KP_HI = const(4)
_KP_LO = const(5)
_KD_HI = const(6)
_KD_LO = const(7)
_KP_BIG = const(8)
_KD_BIG = const(9)
_P_ALPHA = const(10)
_RATE_Q = const(11)
_RATE_CAP = const(12)
_R_ACC = const(13)
_D_ON_MEAS = const(14)
_PREV_E = const(15)
_PREV_M = const(16)
_P_DF = const(17)
_P_DR = const(18)
_P_U = const(19)
# Improved:
_C_KP = const(20)
_C_KD = const(21)
_C_KI = const(22)
_E_LIM = const(23)
_D_LIM = const(24)
_EI_LIM = const(25)
_C_ALPHA = const(26)
_I_MAX = const(27)
_E_BAND = const(28)
_E_MAX = const(29)
_P_BAND = const(30)
_FILL_G = const(31)
_VENT_G = const(32)
_C_BIDIR = const(33)
_C_A = const(34)
_C_B = const(35)
_C_HI = const(36)
_H_I = const(37)
_M_F = const(38)
_R_F = const(39)
_E_PREV = const(40)
_C_DF = const(41)
_I_ACC = const(42)
_SAT = const(43)
_MODE = const(44)
_SIDE = const(45)
_RELIEF = const(46)
_C_U = const(47)
_H_OFF = const(48)  # where its setpoint ring starts in S, and its length
_H_LEN = const(49)
# The joint's law (CONFIG.ctl_kind as the firmware keeps it) and ChannelMap entries:
_LAW = const(50)
_KIND = const(51)
_MAP_A = const(52)
_MAP_B = const(53)
_JW = const(54)
# Per channel, NC words each: ChannelMap.max_duty, PressureEstimate.p, fill_q, vent_q.
_MAX_DUTY = const(108)  # _NJ * _JW
_PEST = const(112)
_FILL_Q = const(116)
_VENT_Q = const(120)
_HIST = const(124)  # the joints' setpoint rings, one after the other

# (attribute, word): what build copies from each object.
_PD_WORDS = (
    ("kp_q", _KP_Q),
    ("kd_q", _KD_Q),
    ("kp_lim", _KP_LIM),
    ("kd_lim", _KD_LIM),
    ("kp_hi", _KP_HI),
    ("kp_lo", _KP_LO),
    ("kd_hi", _KD_HI),
    ("kd_lo", _KD_LO),
    ("kp_big", _KP_BIG),
    ("kd_big", _KD_BIG),
    ("alpha_q", _P_ALPHA),
    ("rate_q", _RATE_Q),
    ("rate_cap", _RATE_CAP),
    ("r_acc", _R_ACC),
    ("d_on_meas", _D_ON_MEAS),
    ("prev_e", _PREV_E),
    ("prev_m", _PREV_M),
    ("d_f", _P_DF),
    ("d_r", _P_DR),
    ("u", _P_U),
)
_IMPROVED_WORDS = (
    ("kp_q", _C_KP),
    ("kd_q", _C_KD),
    ("ki_q", _C_KI),
    ("e_lim", _E_LIM),
    ("d_lim", _D_LIM),
    ("ei_lim", _EI_LIM),
    ("alpha_q", _C_ALPHA),
    ("i_max", _I_MAX),
    ("e_band", _E_BAND),
    ("e_max", _E_MAX),
    ("p_band", _P_BAND),
    ("fill_g", _FILL_G),
    ("vent_g", _VENT_G),
    ("bidir", _C_BIDIR),
    ("a", _C_A),
    ("b", _C_B),
    ("hi", _C_HI),
    ("h_i", _H_I),
    ("m_f", _M_F),
    ("r_f", _R_F),
    ("e_prev", _E_PREV),
    ("d_f", _C_DF),
    ("i_acc", _I_ACC),
    ("sat", _SAT),
    ("mode", _MODE),
    ("side", _SIDE),
    ("relief", _RELIEF),
    ("u", _C_U),
)


def _word(v, what):
    # A word of S: an int (a bool counts) that a 32-bit signed word holds.
    w = int(v)
    if w != v or w < -0x80000000 or w > 0x7FFFFFFF:
        raise ValueError("%s = %r: not a 32-bit int" % (what, v))
    return w


def _channel(v, what, j):
    # A channel the tick indexes by: outside the NC words it would write past them.
    if not 0 <= v < _NC:
        raise ValueError("joint %d: %s = %r is no channel" % (j, what, v))
    return v


def build(pds, ctls, ctl_kind, cmap, pest):
    """``S``, an ``array('i')`` holding the joints' ``PD`` and ``Improved`` objects, their
    laws (``ctl_kind``), the ``ChannelMap`` and the ``PressureEstimate``, as they are now.

    Allocates (run it at CONFIG, beside the objects it copies); the objects are not kept.
    """
    if table.N_JOINTS != _NJ or table.N_CHANNELS != _NC:
        raise ValueError("kernel built for %d joints, %d channels" % (_NJ, _NC))
    if pd.U_MAX != _FULL or improved.FULL != _FULL or channels.FULL != _FULL:
        raise ValueError("kernel built for full scale %d" % _FULL)
    if (
        codec.CONTROLLER_KINDS["IMPROVED"] != _IMPROVED
        or channels.NONE != _NONE
        or channels.SINGLE != _SINGLE
        or improved.FILL != _FILL
        or improved.RELIEVE != _RELIEVE
    ):
        raise ValueError("kernel built for other kind codes")
    n = _HIST
    for j in range(_NJ):
        n += len(ctls[j].hist)
    s = array("i", [0] * n)
    h = _HIST
    for j in range(_NJ):
        o = j * _JW
        for name, w in _PD_WORDS:
            s[o + w] = _word(getattr(pds[j], name), name)
        c = ctls[j]
        for name, w in _IMPROVED_WORDS:
            s[o + w] = _word(getattr(c, name), name)
        s[o + _H_OFF] = h
        s[o + _H_LEN] = len(c.hist)
        for i in range(len(c.hist)):
            s[h + i] = _word(c.hist[i], "hist")
        h += len(c.hist)
        s[o + _LAW] = _word(ctl_kind[j], "ctl_kind")
        if ctl_kind[j] == _IMPROVED:  # its pressure estimates are read by channel
            _channel(c.a, "a", j)
            _channel(c.b, "b", j)
        kind = _word(cmap.kind[j], "kind")
        s[o + _KIND] = kind
        s[o + _MAP_A] = _word(cmap.a[j], "a")
        s[o + _MAP_B] = _word(cmap.b[j], "b")
        if kind != _NONE:
            _channel(cmap.a[j], "act_a", j)
            if kind != _SINGLE:
                _channel(cmap.b[j], "act_b", j)
    for ch in range(_NC):
        s[_MAX_DUTY + ch] = _word(cmap.max_duty[ch], "max_duty")
        s[_PEST + ch] = _word(pest.p[ch], "p")
        s[_FILL_Q + ch] = _word(pest.fill_q[ch], "fill_q")
        s[_VENT_Q + ch] = _word(pest.vent_q[ch], "vent_q")
    return s


def pressure(s, ch):
    """Channel ``ch``'s pressure estimate, 0.01 % (``PressureEstimate.p[ch]``)."""
    return s[_PEST + ch]


@micropython.viper
def reset(s, j: int, sp: int, m: int):
    """``pd.reset(sp, m)`` and ``ctl.reset(sp, m)`` of joint ``j`` (< NJ)."""
    S = ptr32(s)  # noqa: F821 -- viper's pointer casts (builtins there)
    o = j * _JW
    S[o + _PREV_E] = sp - m
    S[o + _PREV_M] = m
    S[o + _P_DF] = 0
    S[o + _P_DR] = 0
    S[o + _R_ACC] = 0
    S[o + _P_U] = 0
    h = S[o + _H_OFF]
    n = S[o + _H_LEN]
    i = 0
    while i < n:
        S[h + i] = sp
        i += 1
    S[o + _H_I] = 0
    S[o + _M_F] = m << 3
    S[o + _R_F] = sp << 3
    S[o + _E_PREV] = (sp << 3) - (m << 3)
    S[o + _C_DF] = 0
    S[o + _I_ACC] = 0
    S[o + _SAT] = 0
    S[o + _MODE] = _FILL
    S[o + _SIDE] = 1
    S[o + _RELIEF] = 0
    S[o + _C_U] = 0


@micropython.viper
def control(s, sp, meas, ff, armed: int, u, err, pump, vent):
    """The STREAMING block of ``Firmware.tick``: per joint ``err`` and ``u`` (0 unless
    armed, else its law's step), then ``pump`` and ``vent`` per channel
    (``ChannelMap.apply``, then each armed IMPROVED joint's ``relief`` through
    ``ChannelMap.relieve``). ``sp``, ``meas``, ``ff`` (STREAM units), ``u``, ``err`` are
    ``array('i')`` of NJ, ``pump``, ``vent`` of NC; ``armed`` the joint mask. Allocates
    nothing.
    """
    S = ptr32(s)  # noqa: F821
    SP = ptr32(sp)  # noqa: F821
    M = ptr32(meas)  # noqa: F821
    FF = ptr32(ff)  # noqa: F821
    U = ptr32(u)  # noqa: F821
    ERR = ptr32(err)  # noqa: F821
    P = ptr32(pump)  # noqa: F821
    V = ptr32(vent)  # noqa: F821
    # Each law in parts, each part one loop over its joints (no loop or branch may span
    # 2 KB of Thumb code where the board compiles this file: see the module's docstring).
    # The joints are independent: each still runs its method's operations in order.
    imp = 0  # the armed IMPROVED joints
    j = 0
    while j < _NJ:
        o = j * _JW
        spj = SP[j]
        mj = M[j]
        ERR[j] = spj - mj
        U[j] = 0  # not armed: u = 0
        if ((armed >> j) & 1) != 0 and S[o + _LAW] == _IMPROVED:
            imp |= 1 << j
            # Improved.step: the setpoint ring, the filters, the error and its derivative
            h = S[o + _H_OFF]
            i = S[o + _H_I]
            ref = S[h + i]
            S[h + i] = spj
            i += 1
            S[o + _H_I] = i if i < S[o + _H_LEN] else 0
            a = S[o + _C_ALPHA]
            rf = S[o + _R_F]
            rf += (((ref << 3) - rf) * a) >> 10
            S[o + _R_F] = rf
            mf = S[o + _M_F]
            mf += (((mj << 3) - mf) * a) >> 10
            S[o + _M_F] = mf

            e = rf - mf
            lim = S[o + _E_MAX]
            if e > lim:
                e = lim
            elif e < -lim:
                e = -lim
            df = S[o + _C_DF]
            df += ((e - S[o + _E_PREV] - df) * a) >> 10
            S[o + _C_DF] = df
            S[o + _E_PREV] = e
        j += 1
    pds = armed & ((1 << _NJ) - 1) & ~imp  # the armed PD joints

    # Improved.step: the hold band, the terms and the integrator; q waits in _C_U
    j = 0
    m = imp
    while m:
        if m & 1:
            o = j * _JW
            e = S[o + _E_PREV]
            df = S[o + _C_DF]
            lim = S[o + _E_BAND]
            if e > lim:
                e -= lim
            elif e < -lim:
                e += lim
            else:
                e = 0
            lim = S[o + _E_LIM]
            x = e
            if x >= lim:
                x = lim
            elif x <= -lim:
                x = -lim
            pt = (S[o + _C_KP] * x) >> 13
            lim = S[o + _D_LIM]
            x = df
            if x >= lim:
                x = lim
            elif x <= -lim:
                x = -lim
            dt = (S[o + _C_KD] * x) >> 13

            sat = S[o + _SAT]
            acc = S[o + _I_ACC]
            i_max = S[o + _I_MAX]
            if (e > 0 and sat <= 0) or (e < 0 and sat >= 0):
                lim = S[o + _EI_LIM]
                x = e
                if x >= lim:
                    x = lim
                elif x <= -lim:
                    x = -lim
                acc += S[o + _C_KI] * x
                lim = i_max << 16
                if acc > lim:
                    acc = lim
                elif acc < -lim:
                    acc = -lim
            it = acc >> 16

            hi = S[o + _C_HI]
            bidir = S[o + _C_BIDIR]
            lo = 0
            if bidir:
                lo = -hi
            q = FF[j] + pt + it + dt
            if q > hi:
                sat = 1
                if acc > 0:
                    x = q - hi
                    if x >= i_max:
                        x = i_max
                    acc = acc - (x << 16) if acc > (x << 16) else 0
                q = hi
            elif q < lo:
                sat = -1
                if acc < 0:
                    x = lo - q
                    if x >= i_max:
                        x = i_max
                    acc = acc + (x << 16) if -acc > (x << 16) else 0
                q = lo
            else:
                sat = 0
            S[o + _SAT] = sat
            S[o + _I_ACC] = acc
            S[o + _C_U] = q
        m >>= 1
        j += 1

    # Improved._servo: the desired signed pressure q -> the output, with the hold band
    j = 0
    m = imp
    while m:
        if m & 1:
            o = j * _JW
            q = S[o + _C_U]
            hi = S[o + _C_HI]
            bidir = S[o + _C_BIDIR]
            band = S[o + _P_BAND]
            side = S[o + _SIDE]
            mode = S[o + _MODE]
            pc = 0
            if bidir:
                if side > 0 and q < -band:
                    side = -1
                    mode = _FILL
                elif side < 0 and q > band:
                    side = 1
                    mode = _FILL
                S[o + _SIDE] = side
                if side > 0:
                    pc = S[_PEST + S[o + _C_A]]
                else:
                    pc = S[_PEST + S[o + _C_B]]
            else:
                pc = S[_PEST + S[o + _C_A]]
            qs = q * side
            if qs < 0:
                qs = 0
            if mode == _FILL:
                if qs < pc - band:
                    mode = _RELIEVE
            elif qs > pc + band:
                mode = _FILL
            S[o + _MODE] = mode
            relief = 0
            uj = 0
            if mode == _FILL:
                d = qs  # the chamber holds more than this: no flow, no switch
                if qs > pc:
                    d = pc + (((qs - pc) * S[o + _FILL_G]) >> 10)
                    if d >= hi:
                        d = hi
                if d < 1:
                    d = 1
                uj = d * side
            else:
                v = 1  # barely open: holds
                if qs <= 0:
                    v = _FULL
                elif qs < pc:
                    g = S[o + _VENT_G]
                    if pc - qs >= (pc * _FULL) // g:
                        v = _FULL
                    else:
                        v = ((pc - qs) * g) // pc
                        if v < 1:
                            v = 1
                if bidir:
                    relief = v * side
                else:
                    uj = -v
            S[o + _RELIEF] = relief
            S[o + _C_U] = uj
            U[j] = uj
        m >>= 1
        j += 1

    # PD.step: the law; u waits in U (the largest part: 1.8 KB of v1.23's code)
    j = 0
    m = pds
    while m:
        if m & 1:
            o = j * _JW
            spj = SP[j]
            mj = M[j]
            e = spj - mj
            if S[o + _D_ON_MEAS]:
                de = S[o + _PREV_M] - mj
            else:
                de = e - S[o + _PREV_E]
            S[o + _PREV_E] = e
            S[o + _PREV_M] = mj
            a = S[o + _P_ALPHA]
            kp_big = S[o + _KP_BIG]
            kd_big = S[o + _KD_BIG]
            uj = 0
            if a < 1024:
                # _filtered
                d = 0
                if de > kd_big:
                    d = _BOUND
                elif de < -kd_big:
                    d = -_BOUND
                else:
                    d = S[o + _KD_HI] * de + ((S[o + _KD_LO] * de) >> 10)
                df = S[o + _P_DF]
                dr = S[o + _P_DR]
                diff = d - df
                low = dr + (diff & 0x3FF) * a - ((a * dr + 0x200) >> 10)
                df += (diff >> 10) * a + (low >> 10)
                dr = low & 0x3FF
                S[o + _P_DF] = df
                S[o + _P_DR] = dr
                if e > kp_big:
                    uj = _BOUND
                elif e < -kp_big:
                    uj = -_BOUND
                else:
                    uj = S[o + _KP_HI] * e + ((S[o + _KP_LO] * e) >> 10) + df + (dr >> 9)
            else:
                lim = S[o + _KP_LIM]
                p = 0
                if e > lim:
                    p = _LIMIT
                elif e < -lim:
                    p = -_LIMIT
                else:
                    p = (S[o + _KP_Q] * e) >> 10
                lim = S[o + _KD_LIM]
                d = 0
                if de > lim:
                    d = _LIMIT
                elif de < -lim:
                    d = -_LIMIT
                else:
                    d = (S[o + _KD_Q] * de) >> 10
                if (p ^ d) < 0 and (p == _LIMIT or p == -_LIMIT or d == _LIMIT or d == -_LIMIT):
                    # _opposed
                    if de > kd_big or de < -kd_big:
                        uj = _FULL if de > 0 else -_FULL
                    elif e > kp_big or e < -kp_big:
                        uj = p + d
                    else:
                        uj = S[o + _KP_HI] * e + ((S[o + _KP_LO] * e) >> 10)
                        uj += S[o + _KD_HI] * de + ((S[o + _KD_LO] * de) >> 10)
                else:
                    uj = p + d
            U[j] = uj
        m >>= 1
        j += 1

    # ChannelMap.apply: safe, then each armed joint's channels
    ch = 0
    while ch < _NC:
        P[ch] = 0
        V[ch] = _FULL
        ch += 1
    j = 0
    while j < _NJ:
        o = j * _JW
        if (pds >> j) & 1:
            # PD.step: the output clip and the rate limit
            uj = U[j]
            if uj > _FULL:
                uj = _FULL
            elif uj < -_FULL:
                uj = -_FULL
            rate = S[o + _RATE_Q]
            if rate:
                last = S[o + _P_U]
                acc = S[o + _R_ACC] + rate
                if acc > S[o + _RATE_CAP]:
                    acc = S[o + _RATE_CAP]
                step = acc >> 10
                if uj > last + step:
                    uj = last + step
                elif uj < last - step:
                    uj = last - step
                c = uj - last
                if c < 0:
                    c = -c
                S[o + _R_ACC] = acc - (c << 10)
            S[o + _P_U] = uj
            U[j] = uj
        kind = S[o + _KIND]
        if kind != _NONE and ((armed >> j) & 1) != 0:
            uj = U[j]
            a = S[o + _MAP_A]
            if kind == _SINGLE:
                if uj > 0:
                    md = S[_MAX_DUTY + a]
                    P[a] = uj if uj < md else md
                    V[a] = 0
                elif uj < 0:
                    V[a] = -uj if -uj < _FULL else _FULL
                else:
                    V[a] = 0  # hold
            else:
                b = S[o + _MAP_B]
                if uj < 0:
                    b = a
                    a = S[o + _MAP_B]
                    uj = -uj
                if uj > 0:
                    md = S[_MAX_DUTY + a]
                    P[a] = uj if uj < md else md
                    V[a] = 0
                    V[b] = _FULL  # the opposing chamber vents, its pump stays off
                else:
                    V[a] = 0
                    V[b] = 0
        j += 1

    # ChannelMap.relieve: a bidirectional IMPROVED joint's vent-only command
    j = 0
    while j < _NJ:
        o = j * _JW
        v = S[o + _RELIEF]
        if (imp >> j) & 1 and v != 0:
            a = S[o + _MAP_A]
            b = S[o + _MAP_B]
            if v < 0:
                a = b
                b = S[o + _MAP_A]
                v = -v
            P[a] = 0
            P[b] = 0
            V[a] = v if v < _FULL else _FULL
            V[b] = _FULL
        j += 1


@micropython.viper
def update_pressure(s, pump, vent):
    """``PressureEstimate.update(pump, vent)``: one tick of the outputs just written."""
    S = ptr32(s)  # noqa: F821
    P = ptr32(pump)  # noqa: F821
    V = ptr32(vent)  # noqa: F821
    ch = 0
    while ch < _NC:
        p = S[_PEST + ch]
        d = P[ch]
        if d > p:  # the pump fills toward its duty and never past it
            p += ((d - p) * S[_FILL_Q + ch] + 512) >> 10
        v = V[ch]
        if v > 0:  # the vent leaks in proportion to its opening
            p -= (((p * v) // _FULL) * S[_VENT_Q + ch] + 512) >> 10
        S[_PEST + ch] = p if p > 0 else 0
        ch += 1
