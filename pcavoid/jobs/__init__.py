"""Jobs over recorded logs: ``replay``, ``info``, grid files and ``sweep``."""
