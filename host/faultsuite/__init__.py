"""The fault suite: faults injected between a real host and the emulated board,
judged from the board's trace."""
