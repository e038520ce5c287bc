"""Tests that run against the wall clock (an emulated board in real time, real signals,
sockets with deadlines, real pseudo-terminals) mark themselves ``realtime``
(``pytestmark = pytest.mark.realtime``); ``tests/system/test_realtime_marks.py`` fails on a
module that sleeps, starts the emulated board, opens a real port or starts a process
without it (tests/support/wallclock.py). ``make test`` runs the others on several processes
and these afterwards on two, so that no more than two emulated boards and hosts share
the machine at once -- the load the fault suite's own two jobs put on it, under which
its bounds hold (a board safe within 210 ms, HELLO within 100 ms of a flood...); the
fault suite then runs one fault at a time. Load can only make the emulated board late
(a spurious failure), never kinder: its bounds are judged from its own trace.
"""
