"""Experiments on a board: one tracked run and its log, the campaign and its report,
identification and tuning, the fault suite; real, emulated or in lockstep."""
