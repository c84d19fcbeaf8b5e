"""A simulated eye-in-hand camera for the tests: four points of a square target, a pinhole
camera that moves with the twists it is given (camera frame, over one period)."""

import numpy as np

FX = FY = 800.0
CX, CY = 320.0, 240.0
PERIOD = 0.08  # s, the paper's 12.5 Hz
# The target: a 10 cm square in the world's z = 0 plane.
TARGET = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0.0]])


def config(id, law=None, **more):
    c = {"id": id, "camera": {"fx": FX, "fy": FY, "cx": CX, "cy": CY}, "points": 4,
         "period": PERIOD, "setpoint": setpoint().tolist()}
    if law is not None:
        c["law"] = law
    c.update(more)
    return c


def rotation(axis_angle):
    """Rodrigues: the rotation by |a| about a."""
    angle = np.linalg.norm(axis_angle)
    if angle < 1e-15:
        return np.eye(3)
    k = axis_angle / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


class Camera:
    """Camera pose in the world: rotation R (camera axes in world) and position t; it looks
    along its z axis, at the target from above."""

    def __init__(self, offset=(0.0, 0.0, 0.0), turn=(0.0, 0.0, 0.0), height=0.5):
        # Camera z pointing down at the target: a half turn about x.
        self.R = rotation(np.array([np.pi, 0.0, 0.0])) @ rotation(np.asarray(turn, float))
        self.t = np.array([0.0, 0.0, height]) + np.asarray(offset, float)

    def points(self):
        """The target's points in pixels, (4, 2)."""
        p = (TARGET - self.t) @ self.R  # world to camera: R^T (P - t), row-wise
        return np.column_stack([FX * p[:, 0] / p[:, 2] + CX, FY * p[:, 1] / p[:, 2] + CY])

    def depths(self):
        return ((TARGET - self.t) @ self.R)[:, 2]

    def move(self, twist, period=PERIOD):
        """Applies a camera-frame twist (vx, vy, vz, wx, wy, wz) for one period."""
        v, w = np.asarray(twist[:3]), np.asarray(twist[3:])
        self.t = self.t + self.R @ v * period
        self.R = self.R @ rotation(w * period)


def setpoint():
    return Camera().points()
