"""The loop closed through the package: a simulated camera converges on its set-point over
every door, and a twist equals the Rust client's for the same measurement, bit for bit."""

import json
import os
import struct
import subprocess

import numpy as np
import pytest

from camera import Camera, config

CLI = os.environ.get("SERVO_CLI", "servo")
MAX_STEPS = 300


@pytest.mark.parametrize("law", ["observer", "known_depth", "adaptive"])
def test_the_camera_converges(client, session_id, law):
    client.create(config(session_id, law={"kind": law}))
    camera = Camera(offset=(0.04, -0.03, 0.1), turn=(0.0, 0.0, 0.3))
    first = np.sqrt(np.mean(np.sum((camera.points() - config(session_id)["setpoint"]) ** 2, 1)))
    speeds = []
    for step in range(MAX_STEPS):
        depths = camera.depths() if law == "known_depth" else None
        r = client.step(session_id, camera.points(), depths=depths)
        assert r.seq == step
        speeds.append(np.linalg.norm(r.twist))
        if r.status == "converged":
            break
        assert r.status == "tracking", r
        camera.move(r.twist)
    assert r.status == "converged", f"{law}: not converged in {MAX_STEPS} steps: {r}"
    assert r.image_error_rms < 0.1 * first
    # Still moving a little (the law converges exponentially), far slower than at the start.
    assert speeds[-1] < 0.1 * speeds[0]
    if law == "observer":
        # The observer has learnt the depths (0.5 m at the goal); the paper's adaptive law
        # is not bound to (its estimates need only make the loop converge).
        np.testing.assert_allclose(r.depths, camera.depths(), rtol=0.05)


def bits(x: float) -> int:
    return struct.unpack("<q", struct.pack("<d", x))[0]


@pytest.mark.parametrize("door", ["http", "zenoh"])
def test_a_twist_is_the_rust_clients_to_the_bit(service, session_id, door, tmp_path):
    import servo_client

    py = servo_client.Client.http(service.http) if door == "http" else \
        servo_client.Client.zenoh([service.zenoh])
    camera = Camera(offset=(0.031, -0.017, 0.07), turn=(0.01, -0.02, 0.2))
    points = camera.points()
    points[2] = np.nan  # one point out of view
    ids = (f"{session_id}-py", f"{session_id}-rust")
    for id in ids:
        py.create(config(id, points=5, setpoint=config(id)["setpoint"] + [[330.0, 250.0]]))
    five = np.vstack([points, [[333.3, 251.7]]])
    mine = py.step(ids[0], five, seq=7)

    m = {"seq": 7, "points": [None if np.isnan(p).any() else p.tolist() for p in five]}
    path = tmp_path / "m.json"
    path.write_text(json.dumps(m))
    door_flags = ["--http", service.http] if door == "http" else ["--zenoh-connect", service.zenoh]
    out = subprocess.run([CLI, *door_flags, "--json", "step", ids[1], "--file", str(path)],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    theirs = json.loads(out.stdout)
    twist = theirs["twist"]["linear"] + theirs["twist"]["angular"]
    assert [bits(x) for x in mine.twist] == [bits(x) for x in twist]
    assert mine.status == theirs["status"] == "tracking"
    assert np.abs(mine.twist).max() > 0
    depths = [np.nan if d is None else d for d in theirs["depths"]]
    assert [bits(x) for x in mine.depths] == [bits(x) for x in depths]
    py.close()


def test_a_shaped_twist_on_free_axes_ramps_and_converges(client, session_id):
    """Acceleration limits and a SCARA's axes from a dict: the first twist is held to the
    ramp and says so, the dropped axes stay zero, and the camera still converges."""
    limits = {"max_linear": 0.1, "max_angular": 0.5,
              "acceleration": {"linear": 0.05, "angular": 0.25}}
    axes = ["linear_x", "linear_y", "linear_z", "angular_z"]
    info = client.create(config(session_id, law={"kind": "known_depth"}, limits=limits,
                                axes=axes, sigma=0.3))
    assert info["config"]["limits"]["acceleration"] == limits["acceleration"]
    assert info["config"]["axes"] == axes
    camera = Camera(offset=(0.03, -0.02, 0.05), turn=(0.0, 0.0, 0.2))
    last = np.zeros(6)
    shaped = []
    for step in range(MAX_STEPS):
        r = client.step(session_id, camera.points(), depths=camera.depths())
        if r.status == "converged":
            break
        assert r.status == "tracking", r
        assert r.moving
        assert r.twist[3] == 0.0 and r.twist[4] == 0.0
        change = (r.twist - last) / 0.08
        assert np.linalg.norm(change[:3]) <= 0.05 * (1 + 1e-9)
        assert np.linalg.norm(change[3:]) <= 0.25 * (1 + 1e-9)
        shaped.append(r.shaped)
        last = r.twist
        camera.move(r.twist)
    assert r.status == "converged", f"not converged in {MAX_STEPS} steps: {r}"
    assert shaped[0] and not shaped[-1]


def quaternion(R):
    """[qx, qy, qz, qw] of a rotation matrix, by Shepperd's method (the branch of the
    largest of the trace and the diagonal, for precision)."""
    m = R
    t = np.trace(m)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        return [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
    q[i] = s / 4
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    return q


def test_an_arm_that_takes_base_twists_converges(client, session_id):
    """A robot whose interface takes the tool's twist in its base frame (a UR's speedL):
    it sends its tool's pose with each measurement, moves its tool as told, and the camera,
    10 cm along the tool's z, converges. Without the pose the measurement is refused."""
    import servo_client

    lever = np.array([0.0, 0.0, 0.1])  # the camera in the tool's frame
    client.create(config(session_id, law={"kind": "known_depth"}, sigma=0.3, twist_frame="base",
                         hand_eye={"position": lever.tolist(), "orientation": [0, 0, 0, 1]}))
    camera = Camera(offset=(0.03, -0.02, 0.06), turn=(0.0, 0.0, 0.2))
    with pytest.raises(servo_client.Rejected, match="tool_pose"):
        client.step(session_id, camera.points(), depths=camera.depths())
    for step in range(MAX_STEPS):
        tool_position = camera.t - camera.R @ lever
        pose = [*tool_position, *quaternion(camera.R)]
        r = client.step(session_id, camera.points(), depths=camera.depths(), tool_pose=pose)
        assert r.frame == "base"
        if r.status == "converged":
            break
        assert r.status == "tracking", r
        # The tool moves as told; the camera, on it, with the lever's swing.
        v_tool, w = r.twist[:3], r.twist[3:]
        v_camera = v_tool + np.cross(w, camera.R @ lever)
        camera.move(np.concatenate([camera.R.T @ v_camera, camera.R.T @ w]))
    assert r.status == "converged", f"not converged in {MAX_STEPS} steps: {r}"
