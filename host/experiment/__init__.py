"""Experiments on a board: one tracked run with its log, the demo over the paper's targets."""
