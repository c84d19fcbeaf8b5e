"""Sessions over every door: create (from a dict and from a TOML file), state, list,
history, set-points, reset, reconfigure, delete."""

import numpy as np
import pytest

import servo_client
from camera import Camera, config, setpoint


def test_a_session_lives_and_goes(client, session_id):
    info = client.create(config(session_id))
    assert info["id"] == session_id
    assert info["config"]["points"] == 4
    assert info["steps"] == 0
    listed = {s["id"] for s in client.list()["sessions"]}
    assert session_id in listed

    camera = Camera(offset=(0.02, 0.0, 0.0))
    for _ in range(3):
        r = client.step(session_id, camera.points())
        camera.move(r.twist)
    state = client.state(session_id)
    assert state["steps"] == 3
    assert state["last"]["seq"] == 2
    history = client.history(session_id, last=2)
    assert [s["seq"] for s in history["steps"]] == [1, 2]

    client.delete(session_id)
    with pytest.raises(servo_client.UnknownSession) as e:
        client.state(session_id)
    assert e.value.code == "unknown_session"
    assert session_id not in {s["id"] for s in client.list()["sessions"]}


def test_a_session_from_a_toml_file(client, session_id, tmp_path):
    path = tmp_path / "arm.toml"
    goal = setpoint()
    path.write_text(
        f'id = "{session_id}"\npoints = 4\nperiod = 0.08\n'
        f"setpoint = {goal.tolist()}\n"
        "[camera]\nfx = 800.0\nfy = 800.0\ncx = 320.0\ncy = 240.0\n"
        '[law]\nkind = "known_depth"\n'
    )
    info = client.create(path)
    assert info["config"]["law"]["kind"] == "known_depth"
    # The same file as a str path.
    info = client.configure(session_id, str(path))
    assert info["steps"] == 0
    camera = Camera(offset=(0.01, 0.0, 0.0))
    r = client.step(session_id, camera.points(), depths=camera.depths())
    assert r.status == "tracking"
    np.testing.assert_allclose(r.depths, camera.depths(), rtol=1e-12)


def test_set_points_and_reset(client, session_id):
    initial = client.create(config(session_id))["depths"]
    camera = Camera(offset=(0.03, 0.01, -0.05))
    for _ in range(5):
        camera.move(client.step(session_id, camera.points()).twist)
    assert client.state(session_id)["depths"] != initial, "the estimates have moved"

    goal = setpoint() + np.array([5.0, -3.0])
    accepted = client.set_setpoint(session_id, goal)
    assert accepted["setpoint"] == session_id
    np.testing.assert_array_equal(np.array(accepted["points"]), goal)
    assert client.state(session_id)["setpoint"] == goal.tolist()

    client.reset(session_id)
    assert client.state(session_id)["depths"] == initial
