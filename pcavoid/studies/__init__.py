"""Closed-loop studies: ``simulate`` over worlds, and a simulated run kept as an MCAP log."""
