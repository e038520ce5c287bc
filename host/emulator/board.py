"""The emulated board: a MicroPython rp2 board in a CPython process, on a pseudo-terminal.

A :class:`Board` owns a flash folder, a pty, the firmware thread (boot.py,
main.py, the REPL), the hardware state the stand-ins drive (PWM, pins, ADC,
watchdog, timers), a plant thread that reads the outputs and writes the ADC
inputs, and the event trace.

Reset behaviour follows the rp2 port. A hard reset (start, ``machine.reset()``,
an unfed watchdog) drives every output safe, forgets everything, and runs
``boot.py`` then ``main.py``. A soft reset (Ctrl-D) keeps the REPL mode, the
watchdog and the GPIO levels, turns PWM off, and runs ``boot.py`` -- and
``main.py`` only when the friendly REPL was active. After ``machine.reset()``
``machine.reset_cause()`` is ``WDT_RESET``, as on the rp2 (it resets through
the watchdog).

Imports search as ``py/builtinimport.c`` does: a folder (package), then ``X.py``,
then ``X.mpy``, which runs only as the source it is proven built from
(:mod:`host.emulator.mpy`).

    board = Board(Path("/tmp/flash"), plant=TrivialPlant())
    board.start()
    print(board.port_path)          # open it with pyserial or mpremote
    board.outputs()                 # {2: 0.0, ...} duty fraction per driven pin
    board.stop()
"""

from __future__ import annotations

import ast
import heapq
import itertools
import queue
import sys
import threading
import time
import traceback
import types
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from host.emulator import rp2
from host.emulator.hardware import Hardware, Ticks
from host.emulator.imports import _Namespace
from host.emulator.plant_io import BoardIO, Plant
from host.emulator.pty_port import PtyPort
from host.emulator.repl import FORCED_EXIT, Repl, format_exception
from host.emulator.resets import BoardStop, HardReset, SoftReset, _async_raise
from host.emulator.trace import FrameSniffer, TraceWriter
from host.emulator.usb_cdc import CdcRx, CdcTx
from host.emulator.vfs import Vfs

# A housekeeping wake-up later than this is the host machine's stall, not the board's.
_HOST_STALL_S = 0.03


class Board:
    """One emulated rp2 board. ``start()`` opens the pty and boots; ``stop()`` ends it safely."""

    HEAP_BYTES = 233_024  # rp2 GC heap of a Pico

    def __init__(
        self,
        flash: Path,
        *,
        trace_path: Path | None = None,
        plant: Plant | None = None,
        plant_hz: float = 1000.0,
        ticks_wrap_s: float = 10.0,
        held_low: Sequence[int] = (),
        unique_id: bytes = b"\xe6\x61\x38\x97\x13\x2f\x52\x2c",
    ) -> None:
        self.trace = TraceWriter(trace_path)
        self.vfs = Vfs(flash)
        self.hw = Hardware(self.trace)
        for pin in held_low:
            self.hw.set_input(int(pin), 0)
        self.ticks = Ticks(ticks_wrap_s)
        self.stdin = CdcRx()
        self.plant = plant
        self.plant_hz = float(plant_hz)
        self.io = BoardIO(self.hw)
        self.unique_id = bytes(unique_id)
        self.cpu_freq_hz = 125_000_000
        self.rtc_offset_s = 0.0
        self.reset_cause = rp2.PWRON_RESET
        self.wdt_scratch = [0] * rp2.WDT_SCRATCH_COUNT
        self.repl_mode = "friendly"
        self.boots = 0

        self._port = PtyPort(self._on_rx, self.stdin.room, self.stdin.wait_room)
        self.port_path = self._port.path
        self._tx = CdcTx(self._port.try_write, self._port.wait_writable)
        self._sniff_rx = FrameSniffer(self.trace, "rx")
        self._sniff_tx = FrameSniffer(self.trace, "tx")
        self._sniff_lock = threading.Lock()
        self._running_code = False

        self._irq_lock = threading.Lock()
        self._interrupt_char = -1
        self._fw_ident: int | None = None
        self._pending_reset: str | None = None
        self._last_inject = 0.0
        self._soft_forced = False

        self._wdt_timeout_s: float | None = None
        self._wdt_deadline: float | None = None

        self._timers: list[tuple[float, int, dict[str, Any]]] = []
        self._timer_ids = itertools.count()
        self._timer_lock = threading.Lock()
        self._irq_queue: queue.SimpleQueue[tuple[Callable[[Any], Any], Any] | None] = (
            queue.SimpleQueue()
        )
        self._scheduled = 0

        self._emulated_files = {"<stdin>", "<string>"}
        self._ns: _Namespace | None = None
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []

    # lifecycle -------------------------------------------------------------
    def start(self) -> Board:
        self.trace.start(port=str(self.port_path), flash=str(self.vfs.root))
        self._port.start()
        for target, name in (
            (self._firmware_thread, "firmware"),
            (self._housekeeping_thread, "housekeeping"),
            (self._irq_thread, "irq"),
            (self._plant_thread, "plant"),
        ):
            if name == "plant" and self.plant is None:
                continue
            t = threading.Thread(target=target, name=name, daemon=True)
            self._threads.append(t)
            t.start()
        return self

    def stop(self) -> None:
        """Outputs safe, firmware stopped, trace flushed and closed, pty closed."""
        if self._stopping.is_set():
            return
        with self.hw.lock:
            self.hw.frozen = True
            self.hw.safe("stop")
        self._stopping.set()
        self.trace.event("stop")
        if self._fw_ident is not None:
            _async_raise(self._fw_ident, BoardStop)
        self._irq_queue.put(None)
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=1.0)
        self.trace.close()
        self._tx.close()
        self._port.close()

    def outputs(self) -> dict[int, float]:
        """Duty fraction per driven pin (PWM, or 0/1 for a digital output)."""
        return self.hw.outputs()

    @property
    def plant_angles(self) -> tuple[float, float] | None:
        theta = getattr(self.plant, "theta_rad", None)
        return tuple(theta) if theta is not None else None  # type: ignore[return-value]

    # console ---------------------------------------------------------------
    def _on_rx(self, data: bytes) -> None:
        if self._running_code:
            with self._sniff_lock:
                self._sniff_rx.feed(data)
        start = 0
        while True:
            ichar = self._interrupt_char
            if ichar < 0:
                self.stdin.put(data[start:])
                return
            i = data.find(bytes([ichar]), start)
            if i < 0:
                self.stdin.put(data[start:])
                return
            self.stdin.put(data[start:i])
            self._keyboard_interrupt()
            start = i + 1

    def _keyboard_interrupt(self) -> None:
        with self._irq_lock:
            if self._interrupt_char >= 0 and self._fw_ident is not None:
                _async_raise(self._fw_ident, KeyboardInterrupt)

    def set_interrupt_char(self, c: int) -> None:
        with self._irq_lock:
            self._interrupt_char = c

    def console_write(self, data: bytes) -> None:
        if self.hw.frozen or not data:
            return
        if self._running_code:
            with self._sniff_lock:
                self._sniff_tx.feed(data)
        self._tx.write(data)

    def console_writable(self) -> bool:
        return self._tx.writable()

    def stdout_text(self, text: str) -> None:
        self.console_write(text.encode("utf-8", "surrogateescape").replace(b"\n", b"\r\n"))

    # Console protocol for the REPL
    def read_char(self) -> int:
        return self.stdin.read_byte()

    def write(self, data: bytes) -> None:
        self.console_write(data)

    def banner(self) -> bytes:
        return (
            'MicroPython %s; %s\r\nType "help()" for more information.\r\n'
            % (rp2.MP_BUILD, rp2.MACHINE_NAME)
        ).encode()

    # running code ------------------------------------------------------------
    def is_emulated_file(self, filename: str) -> bool:
        return filename in self._emulated_files

    def compile(self, source: bytes, filename: str, mode: str) -> types.CodeType:
        self._emulated_files.add(filename)
        if mode == "single":
            tree = ast.parse(source, filename, "single")
            body = [
                ast.Expr(
                    ast.Call(ast.Name("_repl_display", ast.Load()), [stmt.value], []),
                    lineno=stmt.lineno,
                    col_offset=stmt.col_offset,
                )
                if isinstance(stmt, ast.Expr)
                else stmt
                for stmt in tree.body
            ]
            module = ast.Module(body=body, type_ignores=[])
            ast.fix_missing_locations(module)
            return compile(module, filename, "exec", dont_inherit=True)
        return compile(source, filename, mode, dont_inherit=True)

    def _begin_run(self) -> None:
        with self._sniff_lock:
            self._sniff_rx.reset()
            self._sniff_tx.reset()
        self._running_code = True
        self.set_interrupt_char(0x03)

    def _end_run(self) -> None:
        with self._irq_lock:
            self._interrupt_char = -1
            if self._fw_ident is not None:
                _async_raise(self._fw_ident, None)  # drop a Ctrl-C that came too late
        self._running_code = False
        if self._pending_reset is not None:
            raise HardReset(self._pending_reset)

    def execute(self, source: bytes, filename: str, mode: str, print_eof: bool) -> int:
        """``parse_compile_execute``: 1 = ran, 0 = raised, FORCED_EXIT = soft reboot."""
        assert self._ns is not None
        error: BaseException | None = None
        ret = 1
        try:
            self._begin_run()
            try:
                code = self.compile(source, filename, mode)
                exec(code, self._ns.main)
            finally:
                self._end_run()
        except (HardReset, BoardStop):
            raise
        except SystemExit as exc:
            ret = FORCED_EXIT if isinstance(exc, SoftReset) or self._soft_forced else 0
        except BaseException as exc:  # everything the firmware raised, reported like the board
            error = exc
            ret = 0
        if print_eof:
            self.console_write(b"\x04")
        if error is not None:
            self.stdout_text(format_exception(error, self.is_emulated_file))
        if print_eof:
            self.console_write(b"\x04")
        return ret

    def exec_file(self, name: str) -> int:
        """``pyexec_file_if_exists``: a missing file counts as success."""
        host = self.vfs.host_path("/" + name)
        if not host.is_file():
            return 1
        self.trace.event("run", detail=name)
        ret = self.execute(host.read_bytes(), name, "exec", False)
        outcome = {1: "returned", 0: "raised"}.get(ret, "soft reset")
        self.trace.event("run_end", detail="%s %s" % (name, outcome))
        return ret

    # resets --------------------------------------------------------------------
    def request_hard_reset(self, cause: str) -> None:
        """Reset now: outputs safe at once, the firmware thread unwinds and boots."""
        with self._irq_lock:
            if self._pending_reset is None:
                self._pending_reset = cause
                with self.hw.lock:
                    self.hw.frozen = True
                    self.hw.safe(cause)
                self._wdt_deadline = None
            in_firmware = threading.get_ident() == self._fw_ident
            if not in_firmware and self._fw_ident is not None:
                _async_raise(self._fw_ident, HardReset)
                self._last_inject = time.monotonic()
        if in_firmware:
            raise HardReset(cause)

    def request_soft_reset(self) -> None:
        self._soft_forced = True
        raise SoftReset()

    def _power_on(self, cause: str) -> None:
        with self._irq_lock:
            self._pending_reset = None
            if self._fw_ident is not None:
                _async_raise(self._fw_ident, None)
        self._stop_timers()
        # The line stays open across a reset: what mpremote sends after the escape (Ctrl-A
        # for the raw REPL) reaches the new boot. A real board drops off USB instead and
        # the first mpremote fails; here it works first time.
        self._wdt_timeout_s = None
        self._wdt_deadline = None
        self.hw.power_on()
        self.ticks.rebase()
        self.repl_mode = "friendly"
        wdt_like = cause in ("wdt", "machine.reset")
        self.reset_cause = rp2.WDT_RESET if wdt_like else rp2.PWRON_RESET
        if not wdt_like:
            self.wdt_scratch[:] = [0] * rp2.WDT_SCRATCH_COUNT
        self.trace.event("reset", detail=cause)

    def _soft_cycle(self) -> None:
        self._soft_forced = False
        self._ns = _Namespace(self)
        self.boots += 1
        self.trace.event("boot", value=self.boots, detail="mode=%s" % self.repl_mode)
        ret = self.exec_file("boot.py")
        if not ret & FORCED_EXIT and self.repl_mode == "friendly" and ret != 0:
            ret = self.exec_file("main.py")
        if not ret & FORCED_EXIT:
            Repl(self).run()
        self.console_write(b"MPY: soft reboot\r\n")
        self._stop_timers()
        self.hw.soft_reset()
        self.trace.event("reset", detail="soft")

    def _firmware_thread(self) -> None:
        self._fw_ident = threading.get_ident()
        cause: str | None = "power_on"
        while not self._stopping.is_set():
            try:
                while not self._stopping.is_set():
                    try:
                        if cause is not None:
                            self._power_on(cause)
                            cause = None
                        self._soft_cycle()
                    except HardReset as exc:
                        cause = self._pending_reset or (str(exc.args[0]) if exc.args else "hard")
            except HardReset as exc:
                cause = self._pending_reset or (str(exc.args[0]) if exc.args else "hard")
            except BoardStop:
                return
            except BaseException:  # an emulator bug: say so, then behave like a crashed chip
                if self._stopping.is_set():
                    return
                sys.stderr.write("emulator: firmware thread crashed:\n" + traceback.format_exc())
                self.trace.event("crash", detail=traceback.format_exc(limit=1).strip()[-200:])
                with self.hw.lock:
                    self.hw.safe("crash")
                cause = "crash"

    # watchdog, timers, schedule --------------------------------------------------
    def wdt_start(self, timeout_ms: int) -> None:
        self._wdt_timeout_s = timeout_ms / 1000
        self._wdt_deadline = time.monotonic() + self._wdt_timeout_s
        self.trace.event("wdt_start", value=timeout_ms)

    def wdt_feed(self) -> None:
        if self._wdt_timeout_s is not None and self._pending_reset is None:
            self._wdt_deadline = time.monotonic() + self._wdt_timeout_s

    def timer_start(
        self, owner: Any, period_s: float, periodic: bool, callback: Callable[[Any], Any]
    ) -> dict[str, Any]:
        handle = {"owner": owner, "period": period_s, "periodic": periodic, "cb": callback}
        with self._timer_lock:
            heapq.heappush(
                self._timers, (time.monotonic() + period_s, next(self._timer_ids), handle)
            )
        return handle

    def timer_stop(self, handle: dict[str, Any]) -> None:
        handle["stopped"] = True

    def _stop_timers(self) -> None:
        with self._timer_lock:
            for _, _, handle in self._timers:
                handle["stopped"] = True
            self._timers.clear()
        self._scheduled = 0

    def schedule(self, func: Callable[[Any], Any], arg: Any) -> None:
        if self._scheduled >= 4:  # MICROPY_SCHEDULER_DEPTH
            raise RuntimeError("schedule queue full")
        self._scheduled += 1
        self._irq_queue.put((func, arg))

    def run_pending(self) -> None:
        """Called from blocking stand-ins; the interrupt thread runs callbacks on its own."""

    def sleep_s(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.02))

    def gc_mem_free(self) -> int:
        n = len(self._ns.modules) if self._ns is not None else 0
        return max(8192, self.HEAP_BYTES - 20_000 - 4_000 * n)

    def _irq_thread(self) -> None:
        while True:
            item = self._irq_queue.get()
            if item is None or self._stopping.is_set():
                return
            func, arg = item
            if self._pending_reset is not None:
                continue
            try:
                func(arg)
            except (HardReset, BoardStop, SystemExit):
                pass
            except BaseException as exc:  # a callback's error is printed, like the board does
                self.stdout_text(format_exception(exc, self.is_emulated_file))

    def _fire_timers(self, now: float) -> None:
        with self._timer_lock:
            while self._timers and self._timers[0][0] <= now:
                due, tid, handle = heapq.heappop(self._timers)
                if handle.get("stopped"):
                    continue
                self._irq_queue.put((handle["cb"], handle["owner"]))
                if handle["periodic"]:
                    nxt = max(due + handle["period"], now)
                    heapq.heappush(self._timers, (nxt, tid, handle))

    def _housekeeping_thread(self) -> None:
        last = time.monotonic()
        while True:
            step = 0.002 if self._timers or self._wdt_deadline else 0.01
            if self._stopping.wait(step):
                return
            now = time.monotonic()
            # This thread waking far too late means the host machine did not run the
            # emulator at all (a loaded CI box): a real chip never loses that time, so
            # the watchdog does not count it. A hung firmware cannot cause it -- a
            # thread spinning in Python yields the GIL every few ms -- so the watchdog
            # still fires on a hang.
            lost = now - last - step - _HOST_STALL_S
            last = now
            if lost > 0 and self._wdt_deadline is not None:
                self._wdt_deadline += lost
                self.trace.event("host_stall", value=round(lost * 1000))
            deadline = self._wdt_deadline
            if deadline is not None and now > deadline and self._pending_reset is None:
                self.trace.event("wdt_timeout", value=round((self._wdt_timeout_s or 0) * 1000))
                self.request_hard_reset("wdt")
            with self._irq_lock:
                if (
                    self._pending_reset is not None
                    and self._fw_ident is not None
                    and now - self._last_inject > 0.05
                ):
                    # Firmware that swallowed the reset gets it again.
                    _async_raise(self._fw_ident, HardReset)
                    self._last_inject = now
            self._fire_timers(now)
            self.trace.flush_if_due(1.0)

    def _plant_thread(self) -> None:
        """Step the plant in fixed steps of 1/plant_hz, keeping up with the wall clock.

        Fixed steps keep the plant's discretisation cached; after a stall
        (loaded machine) at most 50 steps are caught up, the rest is dropped.
        """
        assert self.plant is not None
        period = 1.0 / self.plant_hz
        next_t = time.monotonic() + period
        failed = False
        next_truth = 0.0
        while not self._stopping.is_set():
            if self.trace.enabled and time.monotonic() >= next_truth:
                # the simulated truth at 100 Hz, for comparing estimated angles with it
                next_truth = time.monotonic() + 0.01
                theta = self.plant_angles
                if theta is not None:
                    self.trace.event("plant", value="%.6f %.6f" % (theta[0], theta[1]))
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            behind = int((time.monotonic() - next_t) / period)
            steps = 1 + min(max(behind, 0), 49)
            next_t += period * (1 + max(behind, 0))
            for _ in range(steps):
                try:
                    self.plant.step(period, self.io)
                except Exception as exc:  # a plant error must not take the board down
                    if not failed:
                        sys.stderr.write("emulator: plant step failed: %r\n" % (exc,))
                        self.trace.event("plant_error", detail=repr(exc)[:200])
                    failed = True
                    break
