"""What ships to a board: the one list ``host flash``, the emulated board's flash and
``tools/check_device.py`` are made from (as micropython-lib's ``manifest.py`` is).

Plain data and no imports, so the host imports it (``from device import manifest``)
and tools load it by path. Paths are repo-relative; each file lands on the board
at the same path (``device/pd.py`` -> ``:device/pd.py``) and ``MAIN`` also as
``:main.py``, which MicroPython runs at boot. A new board module goes in
``FIRMWARE``; a test fails while a ``.py`` in ``FOLDERS`` is in neither list.

    for repo_path, board_path in board_files():
        copy(repo_path, board_path)
"""

# The folders the board imports its packages from (created on the board first).
FOLDERS = ("protocol", "device")

FIRMWARE = (
    "protocol/__init__.py",
    "protocol/cobs.py",
    "protocol/codec.py",
    "protocol/table.py",
    "device/__init__.py",
    "device/board_config.py",
    "device/channels.py",
    "device/control.py",
    "device/firmware.py",
    "device/hal.py",
    "device/kernel.py",
    "device/kernel_viper.py",
    "device/main.py",
    "device/maps.py",
    "device/pd.py",
    "device/ticks.py",
    "device/wire.py",
    "device/wire_viper.py",
)

MAIN = "device/main.py"

# In those folders but never flashed: the host's protocol tools (argparse, json, files)
# and this list.
HOST_ONLY = (
    "protocol/__main__.py",
    "protocol/dump.py",
    "protocol/spec.py",
    "device/manifest.py",
)


def board_files():
    """(repo path, board path) pairs in flashing order; board paths are from the root."""
    pairs = [(path, path) for path in FIRMWARE]
    pairs.append((MAIN, "main.py"))
    return pairs
