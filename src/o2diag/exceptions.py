"""Typed errors of o2diag. Every message names the file, channel or option it concerns.

The CLI turns any :class:`O2DiagError` into a one-line message and exit code 2.
"""

from __future__ import annotations

__all__ = [
    "ChannelError",
    "FileFormatError",
    "NotFittedError",
    "O2DiagError",
    "ParameterError",
    "UnitError",
]


class O2DiagError(Exception):
    """Base class of every error o2diag raises on purpose."""


class ParameterError(O2DiagError, ValueError):
    """A parameter or command-line option has a value outside what is accepted."""


class FileFormatError(O2DiagError):
    """A file cannot be read or written as the format requires (names the file)."""


class ChannelError(O2DiagError, KeyError):
    """A channel is missing or malformed (names the file and the channel)."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one plain line
        return str(self.args[0]) if self.args else ""


class UnitError(O2DiagError, ValueError):
    """A unit is unknown or cannot be converted to the one expected (names file and channel)."""


class NotFittedError(O2DiagError, AttributeError):
    """An estimator was used before ``fit``."""
