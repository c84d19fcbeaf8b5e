"""A closed loop in numpy: a simulated camera looks down at a 10 cm square, sends the
service the square's corners in pixels at 12.5 Hz, and moves with the twist that comes
back, until the corners are where they should be.

    python closed_loop.py [--http http://127.0.0.1:8700 | --zenoh tcp/127.0.0.1:7447]
"""

import argparse

import numpy as np
import servo_client

F, C, T = 800.0, np.array([320.0, 240.0]), 0.08  # focal length (px), centre (px), period (s)
SQUARE = np.array([[-0.05, -0.05, 0], [0.05, -0.05, 0], [0.05, 0.05, 0], [-0.05, 0.05, 0]])


def rotation(w):
    """The rotation by |w| about w (Rodrigues)."""
    a = np.linalg.norm(w)
    if a < 1e-15:
        return np.eye(3)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / a
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def seen(R, t):
    """The square's corners in pixels from a camera at t with axes R (columns)."""
    p = (SQUARE - t) @ R
    return F * p[:, :2] / p[:, 2:] + C


down = rotation(np.array([np.pi, 0, 0]))  # looking straight down
goal = seen(down, np.array([0, 0, 0.5]))
R, t = down @ rotation(np.array([0, 0, 0.4])), np.array([0.05, -0.03, 0.65])

args = argparse.ArgumentParser()
args.add_argument("--http", default="http://127.0.0.1:8700")
args.add_argument("--zenoh")
a = args.parse_args()
client = servo_client.Client.zenoh([a.zenoh]) if a.zenoh else servo_client.Client.http(a.http)
client.configure("numpy-camera", {"camera": {"fx": F, "fy": F, "cx": C[0], "cy": C[1]},
                                  "points": 4, "period": T, "setpoint": goal.tolist()})
for k in range(500):
    r = client.step("numpy-camera", seen(R, t))
    if r.status == "converged":
        break
    v, w = r.twist[:3], r.twist[3:]  # camera frame
    t, R = t + R @ v * T, R @ rotation(w * T)
print(f"{r.status} after {k} steps: {r.image_error_rms:.3f} px rms, depths {np.round(r.depths, 3)} m")
client.delete("numpy-camera")
