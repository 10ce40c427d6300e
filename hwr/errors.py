"""hwr's one error type for bad input.

Owns `InputError`: raised by hwr's input checks only (a missing or unreadable image, data or
model file, a malformed file, an array of the wrong shape, NaN pixels, a non-positive count,
an unknown option value). The `hwr` command line turns exactly this error into one line
`error: ...` on stderr and exit status 2. Anything else that goes wrong (a bug, a failed
write of an output file) is not bad input and must not be raised as `InputError`: the
command prints its cause and exits 1.

Why hwr has its own class rather than the UAV packages' `uav.errors.InputError`: hwr is an
independent package. It imports none of the UAV packages (uav, train, export, hdl,
firmware_sim) and none of them imports it, so it cannot share their error type; the two
classes follow the same contract.

Must not: import anything beyond the standard library, or any UAV package.
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad input from the user or from a file the user supplied.

    A subclass of `ValueError`, so callers that catch `ValueError` keep working. The message
    is one line that names what is wrong.
    """
