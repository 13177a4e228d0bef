"""One exception hierarchy; every message is a sentence a user can act on."""

from __future__ import annotations


class PcavoidError(Exception):
    """Base of every error pcavoid raises on purpose."""


class ConfigError(PcavoidError, ValueError):
    """A parameter, kernel spec or option value is not usable."""


class LogError(PcavoidError):
    """A log cannot be opened or read. The message names the file."""


class TopicError(LogError):
    """No usable scan topic, or several and none chosen."""


class DecodeError(LogError):
    """A message does not decode as the type its connection declares."""
