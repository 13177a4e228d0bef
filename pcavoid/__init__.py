"""pcavoid: replay recorded range scans through the probabilistic-clearance obstacle avoider."""

from pcavoid.errors import ConfigError, DecodeError, LogError, PcavoidError, TopicError

__version__ = "0.1.0"

__all__ = ["ConfigError", "DecodeError", "LogError", "PcavoidError", "TopicError", "__version__"]
