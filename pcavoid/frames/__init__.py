"""Frames: from an opened log to batches of scans (the run's records, the pipeline, read-ahead,
time windows). Imports the core and the readers only."""
