"""The outputs stage: sinks, atomic files, tables, Parquet, Foxglove MCAP and layout."""
