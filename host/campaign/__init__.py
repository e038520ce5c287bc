"""The paper's experiments: many runs over targets, laws and repetitions, their
metrics, figures and report."""
