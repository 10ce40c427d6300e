"""MAVLink 2 signing keys from the command line, for the vehicle and the controller alike.

Owns `signing_key_from_text` and the rule for what a usable key is: 64 hex digits are the
32-byte key itself; anything else is a passphrase of at least `MIN_PASSPHRASE` characters,
hashed with SHA-256 (as MAVProxy's `signing setup` does). An empty or shorter text is
refused (InputError): a key that short would switch signing on with no protection, and an
empty one used to switch it off without a word.
Must not: import pymavlink or anything of the vehicle or the controller.
"""

from __future__ import annotations

import hashlib

from uav.errors import InputError

__all__ = ["MIN_PASSPHRASE", "signing_key_from_text"]

MIN_PASSPHRASE = 8  # characters


def signing_key_from_text(text: str) -> bytes:
    """32-byte signing key: 64 hex digits are the key itself, anything else is a passphrase
    (>= MIN_PASSPHRASE characters) hashed with SHA-256. InputError for an empty or short text."""
    text = str(text)
    if not text:
        raise InputError("--signing-key must not be empty (give 64 hex digits or a passphrase, or leave the "
                         "option out for no signing)")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if len(text) < MIN_PASSPHRASE:
        raise InputError(f"--signing-key is too short: a passphrase needs at least {MIN_PASSPHRASE} characters "
                         f"(or give 64 hex digits), got {len(text)}")
    return hashlib.sha256(text.encode()).digest()
