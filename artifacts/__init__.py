"""The trained models and bundles that ship with edgeflight, found wherever a command runs.

They are installed as package data of this package, so `shipped("planner.ef16")` is the same
file in a checkout, an editable install and a wheel install, from any working folder.
"""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent


def shipped(name: str) -> Path:
    """Path of a shipped artifact (e.g. 'planner.ef16'); it may not exist if a model is not shipped."""
    return HERE / name


__all__ = ["HERE", "shipped"]
