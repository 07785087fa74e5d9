"""Benchmarks and the evaluation protocol (datasets, metrics, peers, reports)."""
