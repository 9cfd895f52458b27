"""Closed-loop simulation in time: the compiled kernel, scenarios and metrics."""
