"""JSON-ready plain data: the one conversion every JSON writer in the project uses.

Owns `to_plain`: numpy arrays and scalars become lists and Python numbers, tuples become
lists, dict keys become strings, and NaN / +-inf become None (JSON has no NaN; null says
"not measured / undefined"). Must not: import anything beyond numpy.
"""

from __future__ import annotations

import math
import sys
from typing import Any

__all__ = ["to_plain"]


def to_plain(obj: Any) -> Any:
    """A JSON-serializable copy of `obj` (see the module docstring for the rules)."""
    if isinstance(obj, dict):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    np = sys.modules.get("numpy")  # no numpy object can exist before numpy is imported
    if np is not None and isinstance(obj, np.ndarray):
        return to_plain(obj.tolist())
    if np is not None and isinstance(obj, np.generic):
        return to_plain(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
