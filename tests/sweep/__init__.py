"""Sweeps: metrics over logs, grid files, the sweep folder."""
