"""The STREAMING tick's control laws as viper code, where MicroPython emits native code.

``device.kernel_viper`` holds them as ``@micropython.viper`` functions over one
``array('i')`` (the RP2040, any port with a native emitter, and the emulated board,
where viper runs as Python); where that module cannot be compiled (the WebAssembly port
has no native emitter) or under CPython, there is no kernel: ``FAST`` is false, every
name below is None, and the firmware keeps stepping the plain classes it copies
(``device.pd``, ``device.control``, ``device.channels``), which are the reference. The
same where the board compiles the ``.py`` and its compiler gives up on a function
(``NotImplementedError: native method too big`` from MicroPython v1.23 on the RP2040,
which ``kernel_viper`` is written to avoid) or runs out of heap (``MemoryError``).

    from device import kernel
    if kernel.FAST:
        S = kernel.build(fw.pd, fw.ctl, fw.ctl_kind, fw.map, fw.pest)     # at CONFIG
        kernel.reset(S, j, sp[j], meas[j])                                # ARMED -> STREAMING
        kernel.control(S, sp, meas, ff, armed, u, err, pump, vent)        # each tick
        kernel.update_pressure(S, pump, vent)                             # after the write
"""

try:
    from device.kernel_viper import build, control, pressure, reset, update_pressure

    FAST = True
except (ImportError, SyntaxError, NotImplementedError, MemoryError):  # as said above
    build = control = pressure = reset = update_pressure = None  # type: ignore[assignment]
    FAST = False
