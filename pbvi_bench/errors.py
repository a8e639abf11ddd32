"""Error types raised by pbvi-bench for bad user input and bad files."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class PbviError(ValueError):
    """Base class of every error pbvi-bench raises on bad input."""


class UnknownNameError(PbviError):
    """A name (task id, policy, body, config key, ...) that is not one of the allowed ones."""


def unknown_name(kind: str, value: object, allowed: Iterable[str]) -> UnknownNameError:
    """An `UnknownNameError` naming `value`, suggesting the closest allowed name and listing all.

    Example: `raise unknown_name("task id", "pbvi/Swimer-v0", ["pbvi/Swimmer-v0"])`.
    """
    allowed = sorted(allowed)
    close = difflib.get_close_matches(str(value), allowed, n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    return UnknownNameError(f"unknown {kind} {value!r}.{hint} Allowed: {', '.join(allowed)}")


class ChecksumError(PbviError):
    """A shipped file whose SHA-256 differs from the manifest, or that is missing."""
