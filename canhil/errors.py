"""One exception tree for canhil.

Every error canhil raises on purpose derives from :class:`CanhilError`. The CLI
prints ``error: <message>`` for a :class:`UserError` (or any ``CanhilError``)
and exits non-zero; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations


class CanhilError(Exception):
    """Root of canhil's exceptions."""


class UserError(CanhilError):
    """A mistake in what the user asked for: a bad option, file or value."""


class DbcError(UserError):
    """The DBC file is missing, malformed or lacks what canhil needs."""


class EncodeError(CanhilError, ValueError):
    """A physical value cannot be encoded (out of range, unknown signal...)."""


class DecodeError(CanhilError, ValueError):
    """A frame cannot be decoded (unknown id, too short)."""


class FaultSpecError(UserError, ValueError):
    """A ``--faults`` specification does not parse."""
