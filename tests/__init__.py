"""The test suite, by layer: protocol/, device/, emulator/, host/, system/; helpers in support/."""
