"""Types of servo_client's extension module (the Rust client, with numpy arrays)."""

import os
from typing import Any, AsyncIterator, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

Config = Union[Dict[str, Any], str, os.PathLike]
Points = npt.ArrayLike  # shape (N, 2), float64, px; a NaN row for a point out of view
PerPoint = npt.ArrayLike  # shape (N,), float64; NaN where there is none
Twist6 = npt.ArrayLike  # (vx, vy, vz) m/s, (wx, wy, wz) rad/s
Pose7 = npt.ArrayLike  # (x, y, z) m, then the unit quaternion (qx, qy, qz, qw)
Image = npt.NDArray[np.uint8]  # (H, W) grey or (H, W, 3) RGB

class StepResult:
    """The result of one step: the twist to apply and the step's report."""

    session: str
    seq: Optional[int]
    twist: npt.NDArray[np.float64]
    """Shape (6,): vx, vy, vz (m/s), wx, wy, wz (rad/s), in `frame`; zero unless moving."""
    frame: str
    """camera, tool or base: the session's twist_frame."""
    depths: npt.NDArray[np.float64]
    """Each point's depth after the step, m, shape (N,); NaN where unknown."""
    depth_std: Optional[npt.NDArray[np.float64]]
    """Each depth's standard deviation, m (the observer law); None for the others."""
    status: str
    """tracking, converged, frozen, holding, singular, too_few_points, stalled (rejected in streams)."""
    estimator: str
    """updated, tracking_only, frozen, not_run."""
    image_error_rms: Optional[float]
    """px"""
    image_error_norm: Optional[float]
    """px"""
    lyapunov: Optional[float]
    """V = |p~|^2, px^2"""
    visible_points: int
    saturated: bool
    shaped: bool
    slowdown: float
    condition_number: Optional[float]
    moving: bool
    detections: Optional[List["Detection"]]
    def to_dict(self) -> Dict[str, Any]: ...

class Detection:
    """A tag found in an image."""

    id: int
    corners: npt.NDArray[np.float64]
    """Shape (4, 2), px: top-left, top-right, bottom-right, bottom-left as printed."""
    centre: npt.NDArray[np.float64]
    """Shape (2,), px."""
    decision_margin: float
    hamming: int

class Event:
    """One event of a session's live stream."""

    name: str
    data: Any

class Results(Iterator[StepResult], AsyncIterator[StepResult]):
    def __iter__(self) -> "Results": ...
    def __next__(self) -> StepResult: ...
    def __aiter__(self) -> "Results": ...
    async def __anext__(self) -> StepResult: ...

class Events(Iterator[Event], AsyncIterator[Event]):
    def __iter__(self) -> "Events": ...
    def __next__(self) -> Event: ...
    def __aiter__(self) -> "Events": ...
    async def __anext__(self) -> Event: ...

class Client:
    """A connection to servo-server, over HTTP or zenoh."""

    @staticmethod
    def http(
        url: str = "http://127.0.0.1:8700",
        *,
        token: Optional[str] = None,
        ca: Optional[Union[str, os.PathLike]] = None,
    ) -> "Client": ...
    @staticmethod
    def zenoh(
        connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
        *,
        mode: str = "peer",
        prefix: str = "servo",
        compact: bool = False,
        express: bool = True,
        user: Optional[str] = None,
        password: Optional[str] = None,
        services: Sequence[str] = (),
        config_file: Optional[Union[str, os.PathLike]] = None,
        multicast_scouting: bool = False,
    ) -> "Client": ...
    def create(self, config: Config) -> Dict[str, Any]: ...
    def configure(self, id: str, config: Config) -> Dict[str, Any]: ...
    def delete(self, id: str) -> None: ...
    def list(self) -> Dict[str, Any]: ...
    def state(self, id: str) -> Dict[str, Any]: ...
    def history(self, id: str, last: int = 100) -> Dict[str, Any]: ...
    def reset(self, id: str) -> None: ...
    def set_setpoint(
        self, id: str, points: Optional[Points] = None, *, tags: Optional[List[Dict[str, Any]]] = None
    ) -> Dict[str, Any]: ...
    def teach(self, id: str, image: Image) -> Dict[str, Any]: ...
    def step(
        self,
        id: str,
        points: Points,
        *,
        depths: Optional[PerPoint] = None,
        velocity: Optional[Twist6] = None,
        stamp_ns: Optional[int] = None,
        tool_pose: Optional[Pose7] = None,
        seq: Optional[int] = None,
        timeout: float = 1.0,
    ) -> StepResult: ...
    def step_image(
        self,
        id: str,
        image: Image,
        *,
        velocity: Optional[Twist6] = None,
        stamp_ns: Optional[int] = None,
        tool_pose: Optional[Pose7] = None,
        seq: Optional[int] = None,
        timeout: float = 2.0,
    ) -> StepResult: ...
    def subscribe(self, id: str) -> Results: ...
    def events(self, id: str) -> Events: ...
    def close(self) -> None: ...
    def __enter__(self) -> "Client": ...
    def __exit__(self, *exc: Any) -> None: ...

def detect(image: Image, *, family: str = "36h11", decimate: int = 2) -> List[Detection]: ...
