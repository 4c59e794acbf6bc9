"""Experiments: the closed loop, metrics, run directories, the paper reproduction."""
