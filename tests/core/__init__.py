"""The pure numpy core: sectors, P, kernels, Q, decisions, records, metrics."""
