"""Tests that run against the wall clock (an emulated board in real time, real signals,
sockets with deadlines) are marked ``realtime``. ``make test`` runs the others on
several processes and these afterwards on two, so that no more than two emulated
boards and hosts share the machine at once -- the load the fault suite's own two
jobs put on it, under which its bounds hold (a board safe within 210 ms, HELLO
within 100 ms of a flood...); the fault suite then runs one fault at a time. Load
can only make the emulated board late (a spurious failure), never kinder: its
bounds are judged from its own trace.
"""

from __future__ import annotations

import pytest

REALTIME_MODULES = {
    "test_campaign",
    "test_cmd_board",
    "test_emulated_firmware",
    "test_emulated_line",
    "test_emulator_mpremote",
    "test_emulator_repl",
    "test_faults",
    "test_flash_commands",
    "test_flash_manifest",
    "test_host_run",
    "test_host_safety",
    "test_host_signals",
    "test_installed",
    "test_main_loop",
    "test_resync",
    "test_runplot",
    "test_scan",
    "test_ble",
    "test_sim_imu",
    "test_sim_source",
    "test_sysid_record",
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.module is not None and item.module.__name__.rsplit(".", 1)[-1] in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)
