"""Evaluation: evaluate, the generalisation suite and its reports, snapshot selection, seed pooling, plots."""
