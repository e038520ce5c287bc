"""What each firmware module adds to a ``gc.collect()`` on the emulated RP2040.

Boots the committed image at its REPL (GP15 low) with the ``.mpy`` files ``softwear
flash`` installs, then imports the manifest's modules one by one in dependency order,
printing after each the time of a ``gc.collect()`` (the second of two) and the heap
in use. A collection marks every live block word by word, so its time follows the
live heap, not the number of modules.

    python bench/rp2040_gc.py          # about 10 s
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.chip import Chip, RawRepl, build_image, check_setup, manifest_files  # noqa: E402

# the manifest's modules, each after what it imports (an import pulls in its own)
MODULES = (
    "protocol.table",
    "protocol.cobs",
    "protocol.codec",
    "device.board_config",
    "device.ticks",
    "device.maps",
    "device.pd",
    "device.control",
    "device.channels",
    "device.kernel_viper",
    "device.kernel",
    "device.wire_viper",
    "device.wire",
    "device.hal",
    "device.firmware",
    "device.main",
)

CODE = """
import gc, time
def t():
    gc.collect()
    s = time.ticks_us(); gc.collect(); return time.ticks_diff(time.ticks_us(), s)
print('(nothing)', t(), gc.mem_alloc())
for m in %r:
    __import__(m)
    print(m, t(), gc.mem_alloc())
"""


def main() -> int:
    check_setup()
    with tempfile.TemporaryDirectory(prefix="bench-gc-") as tmp:
        files = manifest_files(compiled=True, build=Path(tmp))
    files.pop("main.py")  # the REPL, not the firmware, at boot
    with Chip(fs_image=build_image(files), inputs={15: False}) as chip:
        repl = RawRepl(chip)
        repl.enter(timeout_us=60_000_000)
        out = repl.exec(CODE % (MODULES,), timeout_us=120_000_000)
    print("gc.collect() on the emulated RP2040 as the firmware's modules are imported (.mpy):")
    print(f"{'module':22s}{'collect':>10s}{'live heap':>11s}{'+collect':>10s}{'+heap':>8s}")
    last_us = last_b = 0
    for line in out.splitlines():
        name, us, used = line.split()
        print(
            f"{name:22s}{int(us) / 1000:>8.2f}ms{int(used):>11d}"
            f"{(int(us) - last_us) / 1000:>8.2f}ms{int(used) - last_b:>8d}"
        )
        last_us, last_b = int(us), int(used)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
