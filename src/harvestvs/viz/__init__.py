"""Viewers and loggers of runs (optional extras; never imported by the controller side)."""
