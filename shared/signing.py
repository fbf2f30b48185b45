"""MAVLink 2 signing keys as the operator hands them to a run (``mtst run
--mavlink-signing-key-file``): the launcher checks the file before any process starts, each agent
loads it for its vehicles' endpoints (services/uav_agent/mavlink_endpoint.py signs and checks frames).
"""

from __future__ import annotations

from pathlib import Path

SIGNING_KEY_LEN = 32  # bytes (MAVLink 2's secret key)


def load_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key from a file: 64 hexadecimal characters (whitespace around them ignored) or
    exactly 32 raw bytes. Raises ValueError naming the file when it cannot be read or holds anything else."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"MAVLink signing key file {p}: {exc.strerror or exc}") from None
    key = None
    if len(data) == SIGNING_KEY_LEN:
        key = data
    else:
        text = data.strip()
        if len(text) == 2 * SIGNING_KEY_LEN:
            try:
                key = bytes.fromhex(text.decode("ascii"))
            except (UnicodeDecodeError, ValueError):
                key = None
    if key is None:
        raise ValueError(f"MAVLink signing key file {p}: expected 64 hexadecimal characters or 32 raw bytes, "
                         f"found {len(data)} bytes that are neither")
    if not any(key):
        raise ValueError(f"MAVLink signing key file {p}: the key is all zeros (MAVLink's 'no signing')")
    return key
