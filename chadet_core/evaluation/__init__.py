"""Scoring depth maps: the metrics, the evaluator and the classical baselines."""
