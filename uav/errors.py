"""The one error type for bad input.

Owns `InputError`: raised by input checks only (a corrupt file, a wrong shape, a NaN, an
out-of-range option, a malformed packet). Every command line turns exactly this error into
one line `error: ...` on stderr and exit status 2. Anything else that goes wrong (a tool
that failed to build, a crashed synthesis, a bug) is not bad input and must not be raised
as `InputError`: the command prints its cause and exits 1.

Must not: import anything beyond the standard library.
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad input from the user or from a file the user supplied.

    A subclass of `ValueError`, so library callers that catch `ValueError` keep working.
    The message is one line that names what is wrong.
    """
