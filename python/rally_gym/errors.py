"""The errors of rally_gym: everything it raises about a game is a RallyError."""

from __future__ import annotations

from typing import Optional

# Failures that may go away by connecting again (docs/game-bridge-protocol.md, "Timeouts and
# reconnecting"); the other codes are permanent refusals.
RETRYABLE_CODES = frozenset(
    {"ERROR_CODE_TIMEOUT", "ERROR_CODE_SERVER_BUSY", "ERROR_CODE_SHUTTING_DOWN"}
)


class RallyError(Exception):
    """Base class of every error rally_gym raises about a game or its server."""


class ProtocolError(RallyError):
    """The bytes on the wire break rally.game.v1: an over-limit length prefix, a frame cut off
    by the end of the stream, a body that does not decode, or a message in the wrong place."""


class GameError(RallyError):
    """The game server answered with an Error message (and closed the connection).

    `code` is the ErrorCode's name, e.g. "ERROR_CODE_UNKNOWN_STAGE"; `message` is the server's
    text, for people; `address` is the server's, where known."""

    def __init__(self, code: str, message: str, address: Optional[str] = None):
        self.code = code
        self.message = message
        self.address = address
        where = f" from {address}" if address else ""
        super().__init__(f"game error{where}: {code}: {message}")

    @property
    def retryable(self) -> bool:
        """Whether connecting again may help (busy, shutting down, idle timeout)."""
        return self.code in RETRYABLE_CODES


class GameConnectionError(RallyError):
    """The game server cannot be reached, or the connection broke (reset, closed early)."""


class GameTimeout(GameConnectionError):
    """No answer (or no connection) within the client's timeout; the connection is unusable."""
