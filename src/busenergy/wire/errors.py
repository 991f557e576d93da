"""The wire format's one exception.

::

    BusEnergyError (Exception)
     └── InputError (ValueError)        busenergy.errors
          └── WireError                 bytes or JSON that are not a valid message, or a record
                                        that the wire format cannot carry

Decoders raise :class:`WireError` and nothing else for any input, however malformed (a
property test feeds them random bytes); the message names the field and what is expected.
A service counts a :class:`WireError` as one rejected message and goes on.
"""

from __future__ import annotations

from busenergy.errors import InputError


class WireError(InputError):
    """A message that cannot be decoded or encoded (malformed, oversized, wrong version).

    Subclasses :class:`busenergy.errors.InputError` (a ``ValueError``): bad input, never a
    bug; the message says what was expected.
    """


__all__ = ["WireError"]
