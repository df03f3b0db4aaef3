"""The error a user's bad value raises, in a module that imports nothing, so that the light
commands (``gapref export``, the labeling page) can refuse a value without loading the learner."""

from __future__ import annotations


class ConfigError(ValueError):
    """A value a user gave is not accepted; the message is one sentence saying which and why."""
