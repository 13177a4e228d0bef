"""The closed-loop studies: simulate and the run logs."""
