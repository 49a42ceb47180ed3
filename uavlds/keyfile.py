"""Key files: the one format of every key the project reads.

MAVLink 2 signing keys, the fleet key that seals Zenoh payloads and the bundle key that signs
manifests are all 32-byte keys, kept in a file as 64 hex digits (the key itself) or as a
passphrase whose SHA-256 is the key (MAVProxy's ``signing setup PASSPHRASE``). Surrounding
whitespace is ignored. Make one with
``python -c "import secrets; print(secrets.token_hex(32))" > fleet.key``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


class KeyFileError(ValueError):
    """A key file that cannot be read or is empty (a user error)."""

    user_error = True


def key_from_text(text: bytes) -> bytes:
    """The 32-byte key a key file's content stands for: 64 hex digits, or a passphrase's SHA-256."""
    text = text.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    return hashlib.sha256(text).digest()


def read_key_file(path: str | Path, what: str) -> bytes:
    """The key in ``path``; :class:`KeyFileError` naming ``what`` ("bundle key", ...) and the
    path when the file cannot be read or holds nothing."""
    try:
        text = Path(path).read_bytes()
    except OSError as exc:
        raise KeyFileError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if not text.strip():
        raise KeyFileError(f"{path}: the {what} file is empty")
    return key_from_text(text)
