"""One tracked run: the supervisor loop, its IMU sources and feedforward, and the
lockstep engines (a simulated arm with the emulated board in CPython or on the RP2040)."""
