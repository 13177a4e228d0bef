"""The frames stage: the run's records, the pipeline, read-ahead, time windows."""
