"""The jobs: replay, info, grid files, sweep."""
