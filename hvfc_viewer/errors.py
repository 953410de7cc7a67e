"""The project's error types, on the ground floor: every wing raises and catches them."""

from __future__ import annotations


class ConfigError(ValueError):
    """A malformed or impossible parameter; the message names it."""
