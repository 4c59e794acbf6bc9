"""Many trials: the process pool (resumable, Ctrl-C clean) and the run directories they write."""
