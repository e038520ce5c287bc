"""The emulated RP2040: stock MicroPython for the Raspberry Pi Pico on ``rp2040js``, driven
from Python on the chip's own clock.

Where ``host.emulator`` runs the board's files under CPython stand-ins, this runs them
on an emulated Cortex-M0+ with the real ``machine`` module: the real PWM registers,
the real USB CDC, the real timings (optimistic: flash fetches cost nothing). Time moves
only when the host runs the chip, so a run is deterministic and can be coupled to a
simulated plant in lockstep. Modules: ``image`` (the LittleFS image the board boots
with), ``driver`` (:class:`Chip`, the ``node tools/rp2040/chip.mjs`` process), ``repl``
(the raw REPL over the CDC).

    files = manifest_files(compiled=True, build=tmp)       # what `softwear flash --mpy` puts
    with Chip(fs_image=build_image(files)) as chip:
        chip.run_us(3_000_000)                              # boot: 3 s of chip time
        print(chip.read().decode(), chip.duties([2, 3, 4, 5]))
"""

from host.chip.driver import (
    Chip,
    ChipError,
    ChipEvent,
    ChipSetupError,
    DutyChange,
    Pin,
    RunResult,
    check_setup,
)
from host.chip.image import ImageError, build_image, manifest_files, read_image
from host.chip.repl import RawRepl, ReplError

__all__ = [
    "Chip",
    "ChipError",
    "ChipEvent",
    "ChipSetupError",
    "DutyChange",
    "ImageError",
    "Pin",
    "RawRepl",
    "ReplError",
    "RunResult",
    "build_image",
    "check_setup",
    "manifest_files",
    "read_image",
]
