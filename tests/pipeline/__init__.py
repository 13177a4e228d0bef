"""The records of a run and the one pipeline from a log to batches."""
