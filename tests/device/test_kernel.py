"""The viper tick kernel (device/kernel_viper.py) against the plain classes it repeats.

The reference is the STREAMING block of ``Firmware.tick`` over ``device.pd.PD``,
``device.control.Improved`` / ``PressureEstimate`` and ``device.channels.ChannelMap``,
configured through the firmware's own CONFIG path. Three places run the kernel:

- CPython, with a stand-in ``micropython`` module (``viper`` the identity) and the pointer
  casts as memoryviews, as the emulated board (host/emulator) has them: every word of the
  state, every output and every pressure estimate equal the classes' on every tick, over
  random configurations (all of the CONFIG table's ranges) and random input sequences,
  and through the real ``Firmware`` fed STREAM frames.
- The WebAssembly port (no native emitter): ``device.kernel`` falls back, ``FAST`` false.
- The emulated RP2040 (stock MicroPython v1.23.0, the manifest's ``.mpy``): the kernel and
  the classes side by side on host-generated ticks, equal on every tick, allocating
  nothing under ``heap_lock``.
"""

from __future__ import annotations

import ast
import math
import random
import sys
import types
from array import array
from pathlib import Path
from typing import Any

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from device.firmware import IMPROVED, NC, NJ, STREAMING
from host.campaign.controllers import rig_for
from host.link.configure import config_fields, wire_config
from host.rig import load_rig
from protocol import codec
from tests.support.firmware_harness import Bench
from tests.support.mpy_runner import ensure_micropython, run_micropython

REPO = Path(__file__).resolve().parents[2]
BIDIRECTIONAL = codec.ACTUATOR_KINDS["BIDIRECTIONAL"]
SINGLE = codec.ACTUATOR_KINDS["SINGLE"]
ANGLE = 31416  # the wire's angle limit, 1e-4 rad
FF = 10000  # STREAM.ff's limit, 0.01 %


# ---------------------------------------------------------------- the kernel under CPython


def _pointer(fmt: str) -> Any:
    def cast(obj: Any) -> memoryview:
        return memoryview(obj).cast("B").cast(fmt)

    return cast


class _Checked(ast.NodeTransformer):
    """Every arithmetic result of the viper functions through ``_word32``."""

    @staticmethod
    def _wrap(node: ast.expr) -> ast.expr:
        call = ast.Call(ast.Name("_word32", ast.Load()), [node], [])
        return ast.copy_location(call, node)

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:
        viper = any(getattr(d, "attr", None) == "viper" for d in node.decorator_list)
        return self.generic_visit(node) if viper else node

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        return self._wrap(self.generic_visit(node))  # type: ignore[arg-type]

    def visit_UnaryOp(self, node: ast.UnaryOp) -> ast.AST:
        return self._wrap(self.generic_visit(node))  # type: ignore[arg-type]

    def visit_AugAssign(self, node: ast.AugAssign) -> ast.AST:
        self.generic_visit(node)
        assert isinstance(node.target, ast.Name), ast.dump(node)
        value = ast.BinOp(ast.Name(node.target.id, ast.Load()), node.op, node.value)
        target = ast.Name(node.target.id, ast.Store())
        return ast.copy_location(ast.Assign([target], self._wrap(value)), node)


def _word32(x: int) -> int:
    # what a viper int holds: a result beyond it would wrap on the chip, not here
    if not -(1 << 31) <= x < (1 << 31):
        raise OverflowError(f"{x} does not fit a 32-bit viper int")
    return x


def load_kernel(checked: bool = False) -> types.ModuleType:
    """device/kernel_viper.py as the emulated board runs it: viper code as Python.

    ``checked``: every intermediate result of the viper functions must fit 32 bits.
    """
    mp = types.ModuleType("micropython")
    mp.viper = mp.native = lambda f: f  # type: ignore[attr-defined]
    mp.const = lambda x: x  # type: ignore[attr-defined]
    path = REPO / "device" / "kernel_viper.py"
    tree = ast.parse(path.read_text(), str(path))
    if checked:
        tree = ast.fix_missing_locations(_Checked().visit(tree))
    module = types.ModuleType("kernel_viper_checked" if checked else "kernel_viper_python")
    module.__file__ = str(path)
    module.ptr8 = _pointer("B")  # type: ignore[attr-defined]
    module.ptr16 = _pointer("H")  # type: ignore[attr-defined]
    module.ptr32 = _pointer("i")  # type: ignore[attr-defined]
    module._word32 = _word32  # type: ignore[attr-defined]
    saved = sys.modules.get("micropython")
    sys.modules["micropython"] = mp
    try:
        exec(compile(tree, str(path), "exec"), module.__dict__)
    finally:
        if saved is None:
            del sys.modules["micropython"]
        else:
            sys.modules["micropython"] = saved
    return module


K = load_kernel()
K32 = load_kernel(checked=True)


# ---------------------------------------------------------------- configurations


def _limits(name: str) -> tuple[Any, Any]:
    lo, hi = codec.wire_limits(codec.field("CONFIG", name))
    return lo, hi


def _log(rnd: random.Random, lo: float, hi: float) -> float:
    return math.exp(rnd.uniform(math.log(lo), math.log(hi)))


def random_fields(rnd: random.Random) -> dict[str, Any]:
    """CONFIG fields (wire units) from a real rig, then randomised within the table's ranges."""
    rig = load_rig()
    base = rig_for(rnd.choice(("paper", "improved")), rig)
    f = wire_config(config_fields(base))
    if rnd.random() < 0.15:
        return f  # a real configuration as it is
    f["loop_hz"] = rnd.choice((10, 13, 50, 100, 100, 100, 200, 333, 1000))
    chans = [0, 1, 2, 3]
    rnd.shuffle(chans)
    kind, act_a, act_b = [], [], []
    for _ in range(NJ):
        k = rnd.choice((0, SINGLE, SINGLE, BIDIRECTIONAL, BIDIRECTIONAL))
        if k == BIDIRECTIONAL and len(chans) < 2:
            k = SINGLE
        a = chans.pop() if k else rnd.randrange(NC)
        b = chans.pop() if k == BIDIRECTIONAL else codec.NO_CHANNEL
        kind.append(k)
        act_a.append(a)
        act_b.append(b)
    f["act_kind"], f["act_a"], f["act_b"] = tuple(kind), tuple(act_a), tuple(act_b)
    f["max_duty"] = tuple(rnd.choice((0, 10000, rnd.randint(1, 10000))) for _ in range(NC))
    f["pressure_cap"] = (0,) * NC  # the bench has no sensors

    def per_joint(make):
        return tuple(make() for _ in range(NJ))

    def gain(hi):
        return rnd.choice((0.0, _log(rnd, 0.05, hi), hi))

    f["ctl_kind"] = per_joint(lambda: rnd.randint(0, 1))
    f["kp"] = per_joint(lambda: gain(_limits("kp")[1]))
    f["kd"] = per_joint(lambda: gain(_limits("kd")[1]))
    f["ki"] = per_joint(lambda: gain(_limits("ki")[1]))
    improved = [f["ctl_kind"][j] == IMPROVED for j in range(NJ)]
    f["d_filter_ms"] = tuple(
        rnd.choice((0, rnd.randint(1, 200 if improved[j] else 10000))) for j in range(NJ)
    )
    f["rate_limit"] = per_joint(lambda: rnd.choice((0.0, _log(rnd, 1.0, 1e6))))
    f["d_on_meas"] = per_joint(lambda: rnd.randint(0, 1))
    f["i_max"] = per_joint(lambda: rnd.choice((0, 10000, rnd.randint(0, 10000))))
    f["e_band"] = per_joint(lambda: rnd.choice((0, rnd.randint(0, _limits("e_band")[1]))))
    f["e_max"] = per_joint(lambda: rnd.choice((0, rnd.randint(0, _limits("e_max")[1]))))
    f["p_band"] = per_joint(lambda: rnd.choice((0, rnd.randint(0, _limits("p_band")[1]))))
    f["fill_ms"] = per_joint(lambda: rnd.choice((1, 50, rnd.randint(1, 5000))))
    f["vent_ms"] = per_joint(lambda: rnd.choice((1, 50, rnd.randint(1, 5000))))
    f["delay_ms"] = per_joint(lambda: rnd.choice((0, 20, rnd.randint(0, 200))))
    f["timeout_ms"] = (5000,) * NJ
    return f


def extreme_fields(law: str, d_filter_ms: int) -> dict[str, Any]:
    """A rig's CONFIG with the widest gains at the fastest rate, no error clip, no band."""
    f = wire_config(config_fields(rig_for(law, load_rig())))
    f.update(loop_hz=1000, d_filter_ms=(d_filter_ms,) * NJ, e_max=(0, 0), e_band=(0, 0))
    f.update(kp=(1e5, 1e5), kd=(1e4, 1e4), ki=(1e5, 1e5), i_max=(10000, 10000))
    f.update(fill_ms=(1, 1), vent_ms=(5000, 5000), delay_ms=(0, 200), p_band=(0, 0))
    f.update(rate_limit=(0.0, 0.0) if d_filter_ms else (1e6 - 1, 100.0))
    return f


def configured(fields: dict[str, Any]) -> Bench | None:
    """A bench whose firmware accepted ``fields`` (wire units) through CONFIG, or None."""
    b = Bench()
    b.hello()
    b.send("CONFIG", fields, raw=True)
    return b if b.fw.config is not None else None


def rig_bench(fields: dict[str, Any]) -> Bench:
    b = configured(fields)
    assert b is not None, "the firmware refused the CONFIG"
    return b


def random_bench(rnd: random.Random) -> Bench:
    for _ in range(100):
        b = configured(random_fields(rnd))
        if b is not None:
            return b
    raise AssertionError("no random CONFIG accepted in 100 tries")


# ---------------------------------------------------------------- the reference


def plain_control(fw, sp, meas, ff, armed, u, err, pump, vent) -> None:
    """Firmware.tick's STREAMING block, over the firmware's objects."""
    for j in range(NJ):
        err[j] = sp[j] - meas[j]
        if not (armed >> j) & 1:
            u[j] = 0
        elif fw.ctl_kind[j] == IMPROVED:
            u[j] = fw.ctl[j].step(sp[j], meas[j], ff[j], fw.pest.p)
        else:
            u[j] = fw.pd[j].step(sp[j], meas[j])
    fw.map.apply(u, armed, pump, vent)
    for j in range(NJ):
        c = fw.ctl[j]
        if fw.ctl_kind[j] == IMPROVED and (armed >> j) & 1 and c.relief:
            fw.map.relieve(j, c.relief, pump, vent)


def state(fw) -> array:
    return K.build(fw.pd, fw.ctl, fw.ctl_kind, fw.map, fw.pest)


class Pair:
    """The firmware's objects and the kernel's array, stepped alike and compared."""

    def __init__(self, fw, k: types.ModuleType = K) -> None:
        self.fw = fw
        self.k = k
        self.s = state(fw)
        self.plain = [[0] * NJ, [0] * NJ, [0] * NC, [0] * NC]  # u, err, pump, vent
        self.fast = [array("i", [0] * NJ), array("i", [0] * NJ)]
        self.fast += [array("i", [0] * NC), array("i", [0] * NC)]

    def reset(self, sp, meas) -> None:
        for j in range(NJ):
            self.fw.pd[j].reset(sp[j], meas[j])
            self.fw.ctl[j].reset(sp[j], meas[j])
            self.k.reset(self.s, j, sp[j], meas[j])

    def tick(self, sp, meas, ff, armed, full=True) -> None:
        fw = self.fw
        u, err, pump, vent = self.plain
        plain_control(fw, sp, meas, ff, armed, u, err, pump, vent)
        fw.pest.update(pump, vent)
        a = [array("i", v) for v in (sp, meas, ff)]
        self.k.control(self.s, a[0], a[1], a[2], armed, *self.fast)
        self.k.update_pressure(self.s, self.fast[2], self.fast[3])
        assert [list(x) for x in self.fast] == self.plain
        assert [K.pressure(self.s, ch) for ch in range(NC)] == list(fw.pest.p)
        if full:
            assert self.s == state(fw)


def random_ticks(rnd: random.Random, n: int, style: int | None = None):
    """(sp, meas, ff) sequences: anywhere (style 0), the extremes alternating (1), tracking
    with steps, noise, far targets and feedforward reversals (2 to 4)."""
    sp = [rnd.randint(-ANGLE, ANGLE) for _ in range(NJ)]
    meas = [s + rnd.randint(-500, 500) for s in sp]
    ff = [rnd.randint(-FF, FF) for _ in range(NJ)]
    style = rnd.randrange(5) if style is None else style
    for k in range(n):
        for j in range(NJ):
            r = rnd.random()
            if style == 0 or r < 0.05:  # anywhere
                sp[j] = rnd.randint(-ANGLE, ANGLE)
                meas[j] = rnd.randint(-ANGLE, ANGLE)
            elif style == 1:  # the extremes, alternating
                sp[j] = ANGLE if (k + j) % 2 else -ANGLE
                meas[j] = -sp[j] if r < 0.7 else sp[j]
            elif r < 0.1:  # a step of the setpoint
                sp[j] = rnd.randint(-ANGLE, ANGLE)
            else:  # tracking: the measurement follows, noisy
                sp[j] += rnd.randint(-50, 50)
                meas[j] += (sp[j] - meas[j]) // rnd.choice((2, 5, 20)) + rnd.randint(-30, 30)
            sp[j] = max(-ANGLE, min(ANGLE, sp[j]))
            meas[j] = max(-ANGLE, min(ANGLE, meas[j]))
            if rnd.random() < 0.1:  # the feedforward moves, or reverses
                ff[j] = rnd.choice((-FF, FF, -ff[j], rnd.randint(-FF, FF)))
        yield list(sp), list(meas), list(ff)


def check_case(
    rnd: random.Random, n: int = 120, full: bool = True, k: types.ModuleType = K
) -> None:
    b = random_bench(rnd)
    pair = Pair(b.fw, k)
    armed = rnd.choice((3, 3, 3, 1, 2, 0))
    for k, (sp, meas, ff) in enumerate(random_ticks(rnd, n)):
        if k == 0 or rnd.random() < 0.01:  # ARMED -> STREAMING (again)
            pair.reset(sp, meas)
            if rnd.random() < 0.3:
                armed = rnd.randrange(1 << NJ)
        pair.tick(sp, meas, ff, armed, full)


# ---------------------------------------------------------------- CPython tests


def test_the_layout_holds_every_attribute_of_the_classes() -> None:
    from device.control import Improved
    from device.pd import PD

    assert {name for name, _ in K._PD_WORDS} == set(vars(PD()))
    # hist is the ring at the tail; lag is set and never read by Improved
    assert {name for name, _ in K._IMPROVED_WORDS} == set(vars(Improved())) - {"hist", "lag"}
    words = [w for _, w in K._PD_WORDS + K._IMPROVED_WORDS]
    words += [K._H_OFF, K._H_LEN, K._LAW, K._KIND, K._MAP_A, K._MAP_B]
    assert sorted(words) == list(range(K._JW))
    assert (K._MAX_DUTY, K._PEST, K._FILL_Q, K._VENT_Q, K._HIST) == tuple(
        NJ * K._JW + NC * i for i in range(5)
    )


def test_constants_are_the_classes() -> None:
    from device import control, pd

    assert (K._LIMIT, K._BOUND) == (pd._LIMIT, pd._BOUND)
    assert (pd._SHIFT, pd._MASK, pd._HALF, control._Q, control._M, control._QI) == (
        10,
        0x3FF,
        0x200,
        10,
        3,
        16,
    )


def test_build_sizes_the_rings_of_the_configuration() -> None:
    f = wire_config(config_fields(rig_for("improved", load_rig())))
    f["loop_hz"], f["delay_ms"] = 1000, (200, 0)
    b = rig_bench(f)
    s = state(b.fw)
    assert len(b.fw.ctl[0].hist) == 200 and len(b.fw.ctl[1].hist) == 1
    assert len(s) == K._HIST + 201
    assert s[K._H_OFF] == K._HIST and s[K._JW + K._H_OFF] == K._HIST + 200


def test_build_refuses_a_channel_the_tick_would_index_past() -> None:
    b = rig_bench(wire_config(config_fields(load_rig())))
    fw = b.fw
    fw.map.a[1] = NC  # the CONFIG check refuses it; build does not rely on that
    with pytest.raises(ValueError, match="joint 1: act_a = 4 is no channel"):
        state(fw)


@pytest.mark.parametrize("seed", range(40))
def test_equal_to_the_classes_on_random_configurations(seed: int) -> None:
    check_case(random.Random(seed))


def _gain(name: str) -> st.SearchStrategy[float]:
    hi = float(_limits(name)[1])
    return st.sampled_from((0.0, hi)) | st.floats(0.05, hi)


def _wire(name: str, lo: int | None = None) -> st.SearchStrategy[int]:
    a, b = _limits(name)
    return st.integers(a if lo is None else lo, b)


@st.composite
def cases(draw) -> tuple[dict[str, Any], list[tuple[int, ...]], int]:
    """A CONFIG (wire units) and a few ticks of (sp0, sp1, meas0, meas1, ff0, ff1)."""
    law = draw(st.sampled_from(("paper", "improved")))
    f = wire_config(config_fields(rig_for(law, load_rig())))
    f["loop_hz"] = draw(_wire("loop_hz"))
    kind = draw(st.sampled_from(((2, 1), (1, 2), (1, 1), (2, 0), (0, 1), (2, 2))))
    chans = draw(st.permutations(range(NC)))
    a = [chans[0], chans[2]]
    b = [chans[1] if kind[0] == 2 else codec.NO_CHANNEL, chans[3] if kind[1] == 2 else 255]
    f["act_kind"], f["act_a"], f["act_b"] = kind, tuple(a), tuple(b)
    for name in ("kp", "kd", "ki", "rate_limit"):
        f[name] = tuple(draw(_gain(name)) for _ in range(NJ))
    f["ctl_kind"] = tuple(draw(st.integers(0, 1)) for _ in range(NJ))
    f["d_filter_ms"] = tuple(draw(st.integers(0, 200)) for _ in range(NJ))
    for name in ("d_on_meas", "i_max", "e_band", "e_max", "p_band", "delay_ms"):
        f[name] = tuple(draw(_wire(name)) for _ in range(NJ))
    for name in ("fill_ms", "vent_ms"):
        f[name] = tuple(draw(_wire(name, lo=1)) for _ in range(NJ))
    f["max_duty"] = tuple(draw(_wire("max_duty")) for _ in range(NC))
    f["pressure_cap"] = (0,) * NC
    angle = st.integers(-ANGLE, ANGLE)
    ff = st.integers(-FF, FF)
    tick = st.tuples(angle, angle, angle, angle, ff, ff)
    ticks = draw(st.lists(tick, min_size=1, max_size=30))
    return f, ticks, draw(st.integers(0, (1 << NJ) - 1))


@settings(max_examples=60, deadline=None)
@given(cases())
def test_equal_to_the_classes_hypothesis(case) -> None:
    fields, ticks, armed = case
    b = configured(fields)
    assume(b is not None)
    assert b is not None
    pair = Pair(b.fw)
    pair.reset(ticks[0][0:2], ticks[0][2:4])
    for t in ticks:
        pair.tick(t[0:2], t[2:4], t[4:6], armed)


@pytest.mark.parametrize("seed", range(20))
def test_no_intermediate_result_leaves_32_bits(seed: int) -> None:
    check_case(random.Random(1000 + seed), full=False, k=K32)


@pytest.mark.parametrize("law", ["paper", "improved"])
@pytest.mark.parametrize("d_filter_ms", [0, 1, 200])
def test_no_intermediate_result_leaves_32_bits_at_the_extremes(law: str, d_filter_ms: int) -> None:
    # The widest gains at the fastest rate, no error clip, no band: the largest products
    # the classes form, on inputs from one end of the range to the other every tick.
    b = rig_bench(extreme_fields(law, d_filter_ms))
    for style in (0, 1):
        pair = Pair(b.fw, K32)
        for k, (sp, meas, ff) in enumerate(random_ticks(random.Random(style), 200, style)):
            if k == 0:
                pair.reset(sp, meas)
            pair.tick(sp, meas, ff, 3, full=False)


def test_through_the_firmware_streaming() -> None:
    # The real tick, fed STREAM frames: the kernel on the firmware's own inputs gives the
    # firmware's own outputs, and its pressure estimates, on every tick.
    rnd = random.Random(7)
    for law in ("paper", "improved"):
        rig = rig_for(law, load_rig())
        b = Bench()
        b.hello()
        b.configure(rig)
        s = state(b.fw)
        b.send("ARM", {"joint_mask": 3})
        lo = [j.min_rad for j in rig.joint_list]
        hi = [j.max_rad for j in rig.joint_list]
        sp = [(lo[j] + hi[j]) / 2 for j in range(NJ)]
        out = [array("i", [0] * n) for n in (NJ, NJ, NC, NC)]
        streamed = 0
        for k in range(400):
            for j in range(NJ):
                if k % 60 == 0:
                    sp[j] = rnd.uniform(lo[j], hi[j])
            meas = [x + rnd.uniform(-0.05, 0.05) for x in sp]
            meas = [min(max(m, lo[j]), hi[j]) for j, m in enumerate(meas)]
            ff = [rnd.uniform(-100, 100) if law == "improved" else 0.0 for _ in range(NJ)]
            b.stream(tuple(meas), tuple(sp), ff=tuple(ff))
            was = b.fw.state
            b.tick()
            fw = b.fw
            if fw.state == STREAMING:
                if was != STREAMING:
                    for j in range(NJ):
                        K.reset(s, j, fw.sp[j], fw.meas[j])
                ins = [array("i", v) for v in (fw.sp, fw.meas, fw.ff)]
                K.control(s, ins[0], ins[1], ins[2], fw.armed, *out)
                assert [list(x) for x in out] == [list(x) for x in (fw.u, fw.err, fw.pump, fw.vent)]
                streamed += 1
            if fw.uses_pest:
                K.update_pressure(s, array("i", fw.pump), array("i", fw.vent))
            assert [K.pressure(s, ch) for ch in range(NC)] == list(fw.pest.p)
        assert streamed > 390 and b.fw.faults == 0
        assert s == state(b.fw)


def test_the_kernel_module_falls_back_under_cpython() -> None:
    from device import kernel

    assert kernel.FAST is False and kernel.control is None


@pytest.mark.parametrize("error", [NotImplementedError, MemoryError])
def test_the_kernel_module_falls_back_where_the_board_cannot_compile_it(
    error: type[Exception], monkeypatch: pytest.MonkeyPatch
) -> None:
    # What MicroPython v1.23 raises importing a .py with a viper function past its
    # branch range ("native method too big"), or with too little heap to compile it.
    import importlib.abc
    import importlib.util

    import device

    class Refuse(importlib.abc.MetaPathFinder, importlib.abc.Loader):
        def find_spec(self, name, path=None, target=None):
            return (
                importlib.util.spec_from_loader(name, self)
                if name == "device.kernel_viper"
                else None
            )

        def create_module(self, spec):
            return None

        def exec_module(self, module):
            raise error("native method too big")

    monkeypatch.setattr(sys, "meta_path", [Refuse(), *sys.meta_path])
    monkeypatch.delitem(sys.modules, "device.kernel", raising=False)
    monkeypatch.setattr(device, "kernel", None, raising=False)
    kernel = importlib.import_module("device.kernel")
    assert kernel.FAST is False and kernel.control is None and kernel.build is None
    assert "device.kernel_viper" not in sys.modules


def test_beyond_the_wires_gains_as_the_classes_take_them() -> None:
    # PD.configure takes gains CONFIG refuses: the branches only such a gain reaches
    # (a proportional term past 2**28) agree too.
    rnd = random.Random(3)
    for seed in range(20):
        b = rig_bench(wire_config(config_fields(load_rig())))
        for j in range(NJ):
            b.fw.pd[j].configure(
                rnd.choice((5e6, 1e7, 3e7)), rnd.choice((0.0, 1e3, 1e4)), 1000, seed % 3, 0.0, j
            )
        pair = Pair(b.fw)
        for k, (sp, meas, ff) in enumerate(random_ticks(random.Random(seed), 60)):
            if k == 0:
                pair.reset(sp, meas)
            pair.tick(sp, meas, ff, 3)


@pytest.fixture(scope="module")
def _interpreter() -> None:
    ensure_micropython()


def test_the_kernel_falls_back_on_the_webassembly_port(_interpreter) -> None:
    out = run_micropython(
        "from device import kernel\n"
        "print(kernel.FAST, kernel.build, kernel.control)\n"
        "try:\n"
        "    import device.kernel_viper\n"
        "except SyntaxError as exc:\n"
        "    print('SyntaxError:', exc)\n"
    )
    assert out.splitlines() == ["False None None", "SyntaxError: invalid micropython decorator"]


# ---------------------------------------------------------------- on the emulated RP2040

# On the chip: the plain classes in the host's state and the kernel built from them, the
# same ticks through both; per case the mismatching ticks, both digests and the us spent.
CHIP_SCRIPT = b"""\
import micropython
import time
from array import array

from device import kernel
from device.channels import ChannelMap
from device.control import Improved, PressureEstimate
from device.pd import PD
from kernel_cases import CASES

IMPROVED = 1


def _load(obj, attrs):
    for k in attrs:
        setattr(obj, k, attrs[k])
    return obj


def plain(pds, ctls, kinds, cmap, pest, sp, meas, ff, armed, u, err, pump, vent):
    # Firmware.tick's STREAMING block, then the pressure estimate's update
    for j in range(2):
        err[j] = sp[j] - meas[j]
        if not (armed >> j) & 1:
            u[j] = 0
        elif kinds[j] == IMPROVED:
            u[j] = ctls[j].step(sp[j], meas[j], ff[j], pest.p)
        else:
            u[j] = pds[j].step(sp[j], meas[j])
    cmap.apply(u, armed, pump, vent)
    for j in range(2):
        c = ctls[j]
        if kinds[j] == IMPROVED and (armed >> j) & 1 and c.relief:
            cmap.relieve(j, c.relief, pump, vent)
    pest.update(pump, vent)


def digest(h, vals):
    for i in range(len(vals)):
        h = ((h * 33) ^ (vals[i] & 0xFFFF)) & 0xFFFFFF
    return h


def run(case):
    state, ticks = case
    pds = [_load(PD(), d) for d in state["pd"]]
    ctls = [_load(Improved(), d) for d in state["ctl"]]
    cmap = _load(ChannelMap(2, 4), state["map"])
    pest = _load(PressureEstimate(4), state["pest"])
    kinds = state["ctl_kind"]
    s = kernel.build(pds, ctls, kinds, cmap, pest)
    t = array("h", ticks)
    sp, meas, ff = array("i", [0, 0]), array("i", [0, 0]), array("i", [0, 0])
    pl = [array("i", [0] * n) for n in (2, 2, 4, 4)]
    kl = [array("i", [0] * n) for n in (2, 2, 4, 4)]
    kp = array("i", [0] * 4)
    bad = 0
    first = -1
    hp = hk = 0
    t_plain = t_kernel = 0
    for k in range(len(t) // 8):
        o = 8 * k
        for j in range(2):
            sp[j] = t[o + j]
            meas[j] = t[o + 2 + j]
            ff[j] = t[o + 4 + j]
        armed = t[o + 6]
        if t[o + 7]:
            for j in range(2):
                pds[j].reset(sp[j], meas[j])
                ctls[j].reset(sp[j], meas[j])
                kernel.reset(s, j, sp[j], meas[j])
        t0 = time.ticks_us()
        plain(pds, ctls, kinds, cmap, pest, sp, meas, ff, armed, pl[0], pl[1], pl[2], pl[3])
        t1 = time.ticks_us()
        micropython.heap_lock()
        t2 = time.ticks_us()
        kernel.control(s, sp, meas, ff, armed, kl[0], kl[1], kl[2], kl[3])
        kernel.update_pressure(s, kl[2], kl[3])
        t3 = time.ticks_us()
        micropython.heap_unlock()
        t_plain += time.ticks_diff(t1, t0)
        t_kernel += time.ticks_diff(t3, t2)
        for ch in range(4):
            kp[ch] = kernel.pressure(s, ch)
        same = list(kp) == list(pest.p)
        for i in range(4):
            same = same and pl[i] == kl[i]
            hp = digest(hp, pl[i])
            hk = digest(hk, kl[i])
        hp = digest(hp, pest.p)
        hk = digest(hk, kp)
        if not same:
            bad += 1
            if first < 0:
                first = k
    n = len(t) // 8
    print("case", n, bad, first, hp, hk, t_plain, t_kernel)


def main():
    print("fast", kernel.FAST)
    for case in CASES:
        run(case)
"""


def chip_digest(h: int, vals) -> int:
    for v in vals:
        h = ((h * 33) ^ (v & 0xFFFF)) & 0xFFFFFF
    return h


def snapshot(fw) -> dict[str, Any]:
    """The plain objects' attributes, as literals the chip sets them from."""

    def attrs(obj) -> dict[str, Any]:
        return {k: (v if isinstance(v, int) else [int(x) for x in v]) for k, v in vars(obj).items()}

    return {
        "pd": [attrs(p) for p in fw.pd],
        "ctl": [attrs(c) for c in fw.ctl],
        "map": attrs(fw.map),
        "pest": attrs(fw.pest),
        "ctl_kind": [int(k) for k in fw.ctl_kind],
    }


def chip_case(fw, rnd: random.Random, n: int, armed: int | None = None, style=None):
    """(state literal, tick bytes, the host's digest of the plain classes on them)."""
    state_literal = snapshot(fw)
    pair = Pair(fw)
    rows: list[int] = []
    h = 0
    mask = rnd.choice((3, 3, 1, 2)) if armed is None else armed
    for k, (sp, meas, ff) in enumerate(random_ticks(rnd, n, style)):
        reset = k == 0 or rnd.random() < 0.01
        if reset:
            pair.reset(sp, meas)
        pair.tick(sp, meas, ff, mask, full=False)
        for out in pair.plain:
            h = chip_digest(h, out)
        h = chip_digest(h, fw.pest.p)
        rows += [*sp, *meas, *ff, mask, int(reset)]
    return state_literal, array("h", rows).tobytes(), h


def run_on_chip(
    build: Path, compiled: bool, benches, after: str = ""
) -> tuple[list[str], dict[str, Any]]:
    """Boot the chip with the manifest's files (``.mpy``, or ``.py`` the board compiles),
    run the benches' cases through ``CHIP_SCRIPT``, then ``after``: the lines printed
    past the cases, and per bench (its row, the host's digest)."""
    from host import mpy
    from host.chip import Chip, RawRepl, build_image, manifest_files

    rnd = random.Random(2026)
    cases = []
    for name, n, style, armed in benches:
        if name in ("paper", "improved"):
            fw = rig_bench(wire_config(config_fields(rig_for(name, load_rig())))).fw
        elif name == "extreme":  # the classes' product past 2**30: a long int there
            fw = rig_bench(extreme_fields("improved", 0)).fw
        else:
            fw = random_bench(rnd).fw
        cases.append(chip_case(fw, rnd, n, armed, style))
    names = [name for name, *_ in benches]
    data = "CASES = (\n" + "".join(f"    ({s!r}, {t!r}),\n" for s, t, _ in cases) + ")\n"
    extra = {}  # the test's own files: .mpy either way
    for name, src in (("kernel_check", CHIP_SCRIPT), ("kernel_cases", data.encode())):
        (build / f"{name}.py").write_bytes(src)
        mpy.compile_mpy(build / f"{name}.py", build / f"{name}.mpy", f"{name}.py")
        extra[f"{name}.mpy"] = (build / f"{name}.mpy").read_bytes()
    files = manifest_files(compiled=compiled, build=build, extra=extra)
    assert any(
        path.endswith("kernel_viper.mpy" if compiled else "kernel_viper.py") for path in files
    )
    with Chip(fs_image=build_image(files), inputs={15: False}) as chip:  # GP15 low: the REPL
        repl = RawRepl(chip)
        repl.enter(timeout_us=5_000_000)
        out = repl.exec("import kernel_check\nkernel_check.main()\n" + after, timeout_us=60_000_000)
    lines = out.splitlines()
    assert lines[0] == "fast True", lines
    rows = [[int(x) for x in line.split()[1:]] for line in lines[1 : 1 + len(names)]]
    assert all(line.startswith("case ") for line in lines[1 : 1 + len(names)]), lines
    by_name = {name: (row, case[2]) for name, row, case in zip(names, rows, cases, strict=True)}
    return lines[1 + len(names) :], by_name


def _needs_chip() -> None:
    from host import mpy
    from host.chip import ChipSetupError, check_setup

    try:
        check_setup()
    except ChipSetupError as exc:
        pytest.skip(str(exc))
    if not mpy.available():
        pytest.skip("mpy-cross is not installed")


@pytest.fixture(scope="module")
def chip_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    _needs_chip()
    benches = [("paper", 150, 2, 3), ("improved", 150, 2, 3)]  # tracking: the figures
    benches += [("extreme", 100, 1, 3)] + [(f"random {k}", 80, k, None) for k in range(4)]
    return run_on_chip(tmp_path_factory.mktemp("kernel-chip"), True, benches)[1]


@pytest.fixture(scope="module")
def chip_run_py(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[str], dict[str, Any]]:
    # As `softwear flash --py` leaves the board: MicroPython v1.23 compiles the
    # .py itself, and its Thumb emitter has no jump past 2 KB (device/kernel_viper.py).
    _needs_chip()
    benches = [("paper", 30, 2, 3), ("improved", 30, 2, 3)]
    benches += [(f"random {k}", 30, k, None) for k in range(3)]
    after = "from device import wire\nprint('wire', wire.FAST)\n"
    return run_on_chip(tmp_path_factory.mktemp("kernel-chip-py"), False, benches, after)


def test_on_the_chip_the_kernel_equals_the_classes_and_allocates_nothing(chip_run) -> None:
    # (each kernel call ran under heap_lock: an allocation would have raised there)
    for name, (row, host) in chip_run.items():
        n, bad, first, h_plain, h_kernel = row[:5]
        assert (bad, first) == (0, -1), f"{name}: {bad} of {n} ticks differ, the first {first}"
        assert h_plain == h_kernel == host, name


def test_on_the_chip_the_kernel_is_many_times_faster(chip_run) -> None:
    for law in ("paper", "improved"):
        n, t_plain, t_kernel = (chip_run[law][0][i] for i in (0, 5, 6))
        plain_us, kernel_us = t_plain / n, t_kernel / n
        print(f"{law}: plain {plain_us:.0f} us, kernel {kernel_us:.0f} us per tick")
        assert kernel_us * 8 < plain_us, (law, plain_us, kernel_us)


def test_compiled_by_the_chip_the_kernel_runs_and_equals_the_classes(chip_run_py) -> None:
    # (FAST True: device.kernel did not fall back; a fallback would have said False)
    _, runs = chip_run_py
    for name, (row, host) in runs.items():
        n, bad, first, h_plain, h_kernel = row[:5]
        assert (bad, first) == (0, -1), f"{name}: {bad} of {n} ticks differ, the first {first}"
        assert h_plain == h_kernel == host, name
    for law in ("paper", "improved"):
        n, t_plain, t_kernel = (runs[law][0][i] for i in (0, 5, 6))
        print(f"{law} (.py): plain {t_plain / n:.0f} us, kernel {t_kernel / n:.0f} us per tick")
        assert t_kernel * 8 < t_plain, (law, t_plain, t_kernel)


def test_compiled_by_the_chip_the_wire_kernel_runs_too(chip_run_py) -> None:
    after, _ = chip_run_py
    assert after == ["wire True"]
