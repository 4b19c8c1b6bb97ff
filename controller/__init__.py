"""Compensation controller, trajectories (eq 3) and the live loop."""
