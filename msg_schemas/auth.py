"""Authenticated pbetc messages: a per-loop secret key and an HMAC-SHA256 tag in ``header.frame_id``.

DDS Security (SROS2) is not in the PyPI wheels' Fast DDS, so a loop authenticates its own messages, in
the standard types it already uses. Every authenticated message keeps its frame name first and appends
fields separated by ``;``::

    pbetc_boundary_x1;mac=v1:3f2a9c01:<32 hex digits>
    pbetc_grid;held=1797779058639:3;run=5f0c2a9e1b7d3344;boot=1797779058639123456;mac=v1:3f2a9c01:<32 hex digits>

``v1`` is this format; ``3f2a9c01`` the key id (the first 4 bytes of SHA-256 of the key, so a receiver
tells a message signed with another key from a forged one); the tag is the first 16 bytes of
HMAC-SHA256(key, content). The content is everything that gives the message its meaning: the format,
the fully qualified topic name (so the namespace: a message of another loop or another topic does not
verify), the frame with its fields before ``mac`` (held input, run id, sender's start), the stamp, and the payload (the
vector of a ``Vector3Stamped``; height, width, encoding, byte order, step and the data bytes of an
``Image``). :func:`content` defines it exactly.

Keys are 32 random bytes in a file of 64 hex digits, readable by its owner only (``pbetc keygen FILE``);
:func:`load_key` refuses anything else, naming the file and the problem.
"""
from __future__ import annotations

import functools
import hashlib
import hmac
import os
import secrets
import stat
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pbetc_core.validation import ParameterError

from .errors import DecodeError
from .frames import split_frame

__all__ = ["KEY_BYTES", "KeyFileError", "Key", "generate_key", "load_key", "content", "Authenticator", "AUTH_REASONS"]

KEY_BYTES = 32
TAG_BYTES = 16
VERSION = "v1"
AUTH_REASONS = ("unauthenticated", "wrong_key", "bad_mac")
"""DecodeError reasons of :meth:`Authenticator.verify`: no tag, a tag made with another key, a wrong tag."""


class KeyFileError(ParameterError):
    """A key file that cannot be used; the message names the file and what is wrong with it."""


@dataclass(frozen=True)
class Key:
    """A loop's secret and its public id (SHA-256 of the secret, first 4 bytes, hex)."""

    secret: bytes
    path: str = ""

    @functools.cached_property
    def id(self) -> str:  # a SHA-256 of the secret: once per key, not per verified message
        return hashlib.sha256(self.secret).hexdigest()[:8]

    def __repr__(self) -> str:  # never print the secret
        return f"Key(id={self.id}, path={self.path!r})"


def generate_key(path: str | Path) -> Key:
    """Write a new key file (64 hex digits, mode 0600); refuses to overwrite an existing file."""
    p = Path(path)
    secret = secrets.token_bytes(KEY_BYTES)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"key file {p}: already exists (not overwritten)") from None
    except OSError as exc:
        raise KeyFileError(f"key file {p}: cannot create it: {exc.strerror}") from None
    with os.fdopen(fd, "w") as f:
        f.write(secret.hex() + "\n")
    return Key(secret, str(p))


def load_key(path: str | Path) -> Key:
    """The key in ``path``: a regular file that only its owner can read or write, holding 64 hex digits."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise KeyFileError(f"key file {p}: not found (make one with: pbetc keygen {p})") from None
    except OSError as exc:
        raise KeyFileError(f"key file {p}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"key file {p}: not a regular file")
    if st.st_mode & 0o077:
        raise KeyFileError(f"key file {p}: group or others may access it (mode {stat.S_IMODE(st.st_mode):04o}); "
                           f"chmod 600 {p}")
    try:
        text = p.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"key file {p}: unreadable ({exc})") from None
    try:
        secret = bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(f"key file {p}: not hexadecimal digits") from None
    if len(secret) != KEY_BYTES:
        raise KeyFileError(f"key file {p}: {len(secret)} bytes, expected {KEY_BYTES} ({2 * KEY_BYTES} hex digits)")
    return Key(secret, str(p))


def content(topic: str, frame: str, msg: Any) -> bytes:
    """The bytes a tag authenticates (module docstring): ``frame`` is the frame_id without its ``mac`` field."""
    stamp = msg.header.stamp
    head = b"\0".join((b"pbetc-mac", VERSION.encode(), topic.encode(), frame.encode()))
    head += struct.pack("<iI", int(stamp.sec), int(stamp.nanosec))
    if hasattr(msg, "vector"):  # geometry_msgs/Vector3Stamped: inputs, acknowledgements, progress
        v = msg.vector
        return head + struct.pack("<3d", float(v.x), float(v.y), float(v.z))
    if hasattr(msg, "data") and hasattr(msg, "encoding"):  # sensor_msgs/Image: the profile
        return head + struct.pack("<II", int(msg.height), int(msg.width)) + msg.encoding.encode() + b"\0" \
            + struct.pack("<BI", int(msg.is_bigendian), int(msg.step)) + bytes(memoryview(msg.data))
    if hasattr(msg, "temperature"):  # sensor_msgs/Temperature: the boundary measurement (output feedback)
        return head + struct.pack("<2d", float(msg.temperature), float(msg.variance))
    raise TypeError(f"no authenticated content defined for {type(msg).__name__}")


class Authenticator:
    """Signs and verifies messages with one loop's ``key`` (the topic names passed in are fully qualified)."""

    def __init__(self, key: Key) -> None:
        self.key = key
        self._tag_field = f"{VERSION}:{key.id}:"

    def tag(self, topic: str, frame: str, msg: Any) -> str:
        return hmac.digest(self.key.secret, content(topic, frame, msg), "sha256")[:TAG_BYTES].hex()

    def sign(self, topic: str, msg: Any) -> Any:
        """Append the tag to ``msg.header.frame_id`` (which holds the frame and its other fields); returns msg.
        ``topic``: the fully qualified topic name the message is published on."""
        frame = msg.header.frame_id
        msg.header.frame_id = f"{frame};mac={self._tag_field}{self.tag(topic, frame, msg)}"
        return msg

    def verify(self, topic: str, msg: Any) -> dict[str, str]:
        """Check the tag of a received message and strip it (``frame_id`` becomes the bare frame, so the contract's
        decoders apply); returns the frame's other fields. DecodeError with a reason of :data:`AUTH_REASONS`."""
        signed = str(msg.header.frame_id)
        frame, sep, tag_field = signed.rpartition(";mac=")
        if not sep:
            raise DecodeError("unauthenticated", "no mac field in frame_id")
        version, _, rest = tag_field.partition(":")
        key_id, _, tag = rest.partition(":")
        if version != VERSION:
            raise DecodeError("unauthenticated", f"unknown mac format {version!r}")
        if key_id != self.key.id:
            raise DecodeError("wrong_key", f"signed with key {key_id!r}, this loop's is {self.key.id}")
        if not hmac.compare_digest(tag, self.tag(topic, frame, msg)):
            raise DecodeError("bad_mac", "the tag does not match the content")
        name, fields = split_frame(frame)
        msg.header.frame_id = name
        return fields
