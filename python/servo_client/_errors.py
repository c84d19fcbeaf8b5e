"""The exceptions of servo_client. Each carries ``code``, the service's error code as the
service spells it (``invalid_input``, ``unknown_session``, ...: docs/protocol.md), or None
when the service did not answer; and ``message``, for people."""

from typing import Optional


class ServoError(Exception):
    """A call to the service failed."""

    def __init__(self, message: str, code: Optional[str] = None):
        super().__init__(message)
        self.message = message
        self.code = code


class Rejected(ServoError):
    """The service refused the request or measurement; ``code`` says why. A refused
    measurement commands no motion."""


class UnknownSession(ServoError, KeyError):
    """No session of that id (``code`` is ``unknown_session``)."""

    def __str__(self) -> str:
        return self.message


class Timeout(ServoError, TimeoutError):
    """The service did not answer in time."""


class Unreachable(ServoError, ConnectionError):
    """The service could not be reached (not running, wrong address, network down)."""


class ProtocolError(ServoError):
    """The service answered something this client does not understand."""


class InvalidArgument(ServoError, ValueError):
    """A bad argument, found on this side before anything was sent."""
