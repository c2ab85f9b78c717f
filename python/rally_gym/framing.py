"""rally.game.v1 framing: a 4-byte unsigned big-endian body length, then the protobuf body.

A receiver checks the length against its limit before it reads (or allocates) the body
(docs/game-bridge-protocol.md, "Size limits").
"""

from __future__ import annotations

import socket
import struct
from typing import Optional, Type, TypeVar

from google.protobuf.message import DecodeError, Message

from .errors import ProtocolError

# Largest body a client may send (a server refuses more with ERROR_CODE_FRAME_TOO_LARGE).
MAX_CLIENT_FRAME = 64 * 1024
# Largest body a client accepts from a server (the rally client's limit).
MAX_SERVER_FRAME = 8 * 1024 * 1024

_PREFIX = struct.Struct(">I")

M = TypeVar("M", bound=Message)


def encode(message: Message) -> bytes:
    """The frame of `message`: length prefix and body."""
    body = message.SerializeToString()
    return _PREFIX.pack(len(body)) + body


def send(sock: socket.socket, message: Message, max_len: Optional[int] = None) -> None:
    """Sends `message` as one frame; with `max_len`, a body over it is a ProtocolError (and
    nothing is sent)."""
    frame = encode(message)
    size = len(frame) - _PREFIX.size
    if max_len is not None and size > max_len:
        raise ProtocolError(
            f"refusing to send a {type(message).__name__} of {size} bytes: over the "
            f"limit of {max_len} bytes"
        )
    sock.sendall(frame)


def _read_exact(sock: socket.socket, n: int, what: str) -> Optional[bytearray]:
    """Exactly `n` bytes, None on EOF before the first, ProtocolError on EOF after it."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        k = sock.recv_into(view[got:], n - got)
        if k == 0:
            if got == 0:
                return None
            raise ProtocolError(
                f"the stream ended in the middle of {what}: {got} of {n} bytes received"
            )
        got += k
    return buf


def recv(sock: socket.socket, message_cls: Type[M], max_len: int) -> Optional[M]:
    """Reads one frame and decodes it as `message_cls`.

    Returns None on a clean end of stream between frames. Raises ProtocolError for a length
    prefix over `max_len` (checked before any of the body is read), an end of stream in the
    middle of a frame, or a body that does not decode. Socket errors and timeouts propagate
    as OSError (socket.timeout)."""
    prefix = _read_exact(sock, _PREFIX.size, "a frame's length prefix")
    if prefix is None:
        return None
    (n,) = _PREFIX.unpack(prefix)
    if n > max_len:
        raise ProtocolError(
            f"frame length prefix of {n} bytes is over the limit of {max_len} bytes"
        )
    body = b"" if n == 0 else _read_exact(sock, n, f"a frame of {n} bytes")
    if body is None:
        raise ProtocolError(f"the stream ended after a length prefix of {n} bytes, before the body")
    message = message_cls()
    try:
        message.ParseFromString(bytes(body))
    except DecodeError as err:
        raise ProtocolError(
            f"a frame of {n} bytes does not decode as {message_cls.__name__}: {err}"
        ) from err
    return message
