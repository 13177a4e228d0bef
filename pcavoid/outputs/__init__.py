"""Outputs: where a replay's decisions go (the sink contract and its registry, atomic files,
CSV/JSONL tables, Parquet, Foxglove MCAP). Imports frames, readers and the core only."""
