"""Authenticated fault release in the manner of AUTOSAR SecOC (no Qt; both ends use it).

The station publishes a fresh challenge (``Freshness``, 32 random bits) in every heartbeat and
renews it whenever it enters a hold and after every ClearFaults it receives, accepted or not. A
ClearFaults carries the challenge's low 16 bits and a MAC truncated to 32 bits: HMAC-SHA256
under the per-robot pairing key over the frame's identifier, its authenticated payload (byte 1:
counter and reserved nibble, bytes 2..3: the freshness it answers) and the full 32-bit
freshness. A recorded clear never verifies again (the challenge it answered is gone), a forged
one needs the key.

The pairing key (32 random bytes) is created on first pairing and kept in the user's config
directory (beside ``ppcm.toml``, ``config.user_config_path``) as ``station.key`` with mode
0600; ``$PPCM_STATION_KEY`` names another file (the tests use one of their own). The station
firmware holds the same key; the simulator gets it through its construction.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import secrets
import stat
from pathlib import Path

from ppcm_gui.core.config import user_config_path

KEY_BYTES = 32
MAC_BITS = 32
FRESHNESS_BITS = 32
FRESHNESS_TX_BITS = 16  # low bits of the freshness repeated in the ClearFaults frame
KEY_ENV = "PPCM_STATION_KEY"
KEY_FILE = "station.key"


class PairingKeyError(ValueError):
    """The pairing key file is unreadable, of the wrong size or readable by others."""


def pairing_key_path() -> Path:
    """``$PPCM_STATION_KEY``, else ``station.key`` beside the user config file."""
    env = os.environ.get(KEY_ENV)
    if env:
        return Path(env)
    return user_config_path().parent / KEY_FILE


def load_or_create_key(path: Path | str | None = None) -> bytes:
    """The pairing key at ``path`` (default :func:`pairing_key_path`), created if missing.

    Created with mode 0600 atomically (``O_EXCL``: two first pairings cannot write two keys).
    Refuses a key file of the wrong size or one that group or others may read.
    """
    p = Path(path) if path is not None else pairing_key_path()
    if not p.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
        key = secrets.token_bytes(KEY_BYTES)
        try:
            fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            pass  # paired concurrently: read theirs
        else:
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(key)
                    f.flush()
                    os.fsync(f.fileno())
            except BaseException:
                with contextlib.suppress(OSError):
                    p.unlink()
                raise
            return key
    mode = stat.S_IMODE(p.stat().st_mode)
    if os.name != "nt" and mode & 0o077:
        raise PairingKeyError(
            f"{p}: pairing key readable by others (mode {mode:04o}); run chmod 600 {p}"
        )
    key = p.read_bytes()
    if len(key) != KEY_BYTES:
        raise PairingKeyError(f"{p}: {len(key)} bytes, expected a {KEY_BYTES}-byte pairing key")
    return key


def new_freshness() -> int:
    """A fresh 32-bit challenge (never 0, so "no heartbeat yet" cannot be mistaken for one)."""
    return secrets.randbits(FRESHNESS_BITS) or 1


def clear_mac(key: bytes, frame_id: int, auth_payload: bytes, freshness: int) -> int:
    """Truncated MAC (``MAC_BITS``) over identifier, authenticated payload and freshness."""
    msg = (
        int(frame_id).to_bytes(2, "big")
        + bytes(auth_payload)
        + (int(freshness) % (1 << FRESHNESS_BITS)).to_bytes(4, "big")
    )
    digest = hmac.new(key, msg, hashlib.sha256).digest()
    return int.from_bytes(digest[: MAC_BITS // 8], "big")


def verify_clear(key: bytes, frame_id: int, auth_payload: bytes, freshness: int, mac: int) -> bool:
    expected = clear_mac(key, frame_id, auth_payload, freshness)
    return hmac.compare_digest(expected.to_bytes(4, "big"), int(mac).to_bytes(4, "big"))
