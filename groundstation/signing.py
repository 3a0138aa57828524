"""MAVLink 2 signing keys: 32 bytes from a key file, or a passphrase hashed with SHA-256 (the
convention of QGroundControl and MAVProxy's ``signing setup``)."""

import hashlib
from pathlib import Path

from codegen.errors import LqigdgError

__all__ = ["add_signing_arguments", "key_from_arguments", "load_key"]


def load_key(key_file=None, passphrase=None):
    """The 32-byte key, or None when neither is given.

    A key file holds the 32 raw bytes, or 64 hexadecimal digits (whitespace ignored).
    """
    if key_file is not None and passphrase is not None:
        raise LqigdgError("signing: give a key file or a passphrase, not both")
    if passphrase is not None:
        if not passphrase:
            raise LqigdgError("signing: the passphrase is empty")
        return hashlib.sha256(passphrase.encode()).digest()
    if key_file is None:
        return None
    try:
        raw = Path(key_file).read_bytes()
    except OSError as e:
        raise LqigdgError(f"signing: cannot read the key file {key_file}: {e.strerror}") from None
    if len(raw) == 32:
        return raw
    text = raw.decode("ascii", errors="replace").strip()
    try:
        key = bytes.fromhex("".join(text.split()))
    except ValueError:
        key = b""
    if len(key) != 32:
        raise LqigdgError(f"signing: {key_file} holds neither 32 raw bytes nor 64 hex digits ({len(raw)} bytes)")
    return key


def add_signing_arguments(parser):
    """The ``--key-file`` / ``--passphrase`` options of every command that talks to a signed rig."""
    g = parser.add_argument_group("MAVLink 2 signing")
    g.add_argument("--key-file", default=None, help="32-byte key (raw, or 64 hex digits)")
    g.add_argument("--passphrase", default=None, help="hashed with SHA-256, as QGroundControl and MAVProxy do")


def key_from_arguments(args):
    """The key that :func:`add_signing_arguments`' options give (None: unsigned)."""
    return load_key(args.key_file, args.passphrase)
