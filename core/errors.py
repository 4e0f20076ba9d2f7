"""The error types of OmniSfM. The command line maps them to the exit codes of the contract:
:class:`InputError` -> 2 (bad input), :class:`EstimationError` -> 3 (estimation failed)."""

from __future__ import annotations


class OmniSfmError(Exception):
    """Base class of every error OmniSfM raises on purpose."""


class InputError(OmniSfmError, ValueError):
    """Bad input: an unreadable or malformed file, a wrong value, too few matches.

    The message names the file, field or value at fault.
    """


class EstimationError(OmniSfmError, RuntimeError):
    """An estimation failed, e.g. no model with enough inliers."""
