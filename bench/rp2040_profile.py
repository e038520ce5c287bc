"""Where the emulated RP2040 spends its instructions while the firmware works: a profile by C function.

Boots the committed image with the manifest's ``.mpy`` files and a ``main.py`` that runs
the boot probe (``device.main.measure_capacity_hz``: a scratch firmware streaming both
joints through the real loop), counts the instructions executed at each program counter
over ``--ms`` of chip time from ``--skip`` after the probe starts (``Chip.profile``), and
names them from the image's symbols. ``--callers FN`` counts who called ``FN`` instead
(its callers' return addresses), one level at a time.

The symbols come from the ELF of the same build: ``KEEP_BUILD=1
tools/rp2040/build_firmware.sh ...`` keeps its tree, and the ELF is
``.../ports/rp2/build-RPI_PICO/firmware.elf`` (the script checks that its UF2 is the
committed one, by sha256). ``arm-none-eabi-nm`` reads it.

    python bench/rp2040_profile.py --elf firmware.elf                  # top functions
    python bench/rp2040_profile.py --elf firmware.elf --callers gc_alloc
"""

from __future__ import annotations

import argparse
import bisect
import collections
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.chip import Chip, build_image, check_setup, manifest_files  # noqa: E402

MAIN = b"""
from device import main as bm, hal, board_config as cfg
hal.Hardware(cfg)  # outputs safe, as main.py does first
board = bm.Board(cfg)
print("@@PROBE")
hz, why = bm.measure_capacity_hz(board, lambda line: hal.probe_link(cfg, line))
print("@@END", hz, why)
"""


class Symbols:
    """The image's functions by address, from ``arm-none-eabi-nm``."""

    def __init__(self, elf: Path) -> None:
        out = subprocess.run(
            ["arm-none-eabi-nm", "-n", "--defined-only", str(elf)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        self.rows: list[tuple[int, str]] = []
        for line in out.splitlines():
            parts = line.split(maxsplit=2)
            if len(parts) == 3 and parts[1] in "tTwW":
                self.rows.append((int(parts[0], 16), parts[2]))
        self.addrs = [a for a, _ in self.rows]
        self.by_name = {n: a for a, n in self.rows}

    def name(self, pc: int) -> str:
        i = bisect.bisect_right(self.addrs, pc & ~1) - 1
        return self.rows[i][1] if i >= 0 else f"0x{pc:08x}"


def profile(skip_ms: int, ms: int, watch: int | None) -> tuple[dict[int, int], str]:
    with tempfile.TemporaryDirectory(prefix="bench-profile-") as tmp:
        files = manifest_files(compiled=True, build=Path(tmp))
    files["main.py"] = MAIN
    with Chip(fs_image=build_image(files)) as chip:
        out = b""
        while b"@@PROBE" not in out:
            chip.run_us(1000)
            out += chip.read()
            if chip.now_us() > 20_000_000:
                raise SystemExit("the probe did not start within 20 s of chip time")
        chip.run_us(skip_ms * 1000)
        chip.profile(True, watch=watch)
        chip.run_us(ms * 1000)
        counts = chip.profile(False)
        chip.run_us(2_000_000)
        out += chip.read()
    text = out.replace(b"\x00", b"").decode(errors="replace")
    end = [line for line in text.splitlines() if line.startswith("@@END")]
    return counts, end[0] if end else "(the probe had not ended)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--elf", type=Path, required=True, help="the image's firmware.elf")
    ap.add_argument("--skip", type=int, default=500, help="ms after the probe starts (500)")
    ap.add_argument("--ms", type=int, default=140, help="ms of chip time profiled (140)")
    ap.add_argument("--callers", metavar="FN", help="count FN's callers instead")
    ap.add_argument("--top", type=int, default=20)
    args = ap.parse_args()
    check_setup()
    syms = Symbols(args.elf)
    watch = None
    if args.callers:
        if args.callers not in syms.by_name:
            raise SystemExit(f"--callers {args.callers}: no such function in {args.elf}")
        watch = syms.by_name[args.callers]
    counts, end = profile(args.skip, args.ms, watch)
    by: collections.Counter[str] = collections.Counter()
    for pc, n in counts.items():
        if watch is None and pc >= 0:
            by[syms.name(pc)] += n
        elif watch is not None and pc < 0:
            by[syms.name(-pc)] += n  # a return address: the calling function
    total = sum(by.values())
    what = f"calls of {args.callers}, by caller" if watch else "instructions, by function"
    print(f"{what} over {args.ms} ms of chip time ({total} in all); {end}")
    for name, n in by.most_common(args.top):
        print(f"{n:>10d} {100 * n / max(1, total):5.1f}%  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
