"""``-o decisions.mcap``: the Foxglove MCAP writer and its layout."""
