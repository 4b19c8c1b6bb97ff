"""Benchmark runner, accuracy metrics and speed scripts."""
