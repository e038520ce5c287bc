"""Identification and tuning: record open-loop steps, fit the plant models, tune gains."""
