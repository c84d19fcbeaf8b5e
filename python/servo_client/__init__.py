"""servo_client: the Python client of servo-server.

The service runs the adaptive image-based visual servoing law of Conticelli and Allotta:
a robot sends what its camera sees (points in pixels, or the camera frame itself) and gets
back the camera twist that moves it toward its set-point.

    import numpy as np
    import servo_client

    client = servo_client.Client.http("http://127.0.0.1:8700")
    client.create({"id": "arm1", "camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240},
                   "points": 4, "setpoint": [[300, 200], [340, 200], [340, 280], [300, 280]]})
    result = client.step("arm1", np.array([[290, 190], [335, 195], [345, 285], [295, 290.0]]))
    result.twist   # numpy (6,): vx, vy, vz (m/s), wx, wy, wz (rad/s), camera frame

Units: pixels for points, metres for depths, seconds for timeouts, m/s and rad/s for
twists, nanoseconds for stamps. Every failure raises a ServoError (see its subclasses),
whose ``code`` is the service's error code.
"""

from ._errors import (
    InvalidArgument,
    ProtocolError,
    Rejected,
    ServoError,
    Timeout,
    UnknownSession,
    Unreachable,
)
from ._native import (
    Client,
    Detection,
    Event,
    Events,
    Results,
    StepResult,
    __version__,
    detect,
)

__all__ = [
    "Client",
    "Detection",
    "Event",
    "Events",
    "InvalidArgument",
    "ProtocolError",
    "Rejected",
    "Results",
    "ServoError",
    "StepResult",
    "Timeout",
    "UnknownSession",
    "Unreachable",
    "__version__",
    "detect",
]
