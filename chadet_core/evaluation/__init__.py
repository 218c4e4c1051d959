"""Scoring depth maps: the metrics, the evaluator and bootstrap intervals over worlds. It runs no
model itself (the caller passes a predictor in), so it imports nothing of `chadet_core.inference`."""
