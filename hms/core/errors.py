"""The error every bad input raises: one line naming the file, the key and the fix.

Below every module that reads a file, so that each can raise it without importing the others.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A profile, prior or catalogue file is invalid. The message names the file and the key."""
