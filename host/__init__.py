"""Host supervisor and tools for closed-loop control of pneumatic soft wearables."""

__version__ = "0.1.0"
