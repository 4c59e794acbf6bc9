"""Studies and reports: the paper reproduction, sweeps, the docs' measured tables, detector evaluation and training."""
