"""MicroPython firmware for the pneumatic wearable's control board.

``device.main`` boots and runs the loop; ``device.firmware`` is the logic
(state machine, safety, link handling), ``device.pd`` the controller,
``device.channels`` the joint -> pump/valve mapping and ``device.hal`` the
only module that touches ``machine``. Everything but ``hal`` and ``main``
runs unchanged under CPython and under a MicroPython interpreter.
"""
