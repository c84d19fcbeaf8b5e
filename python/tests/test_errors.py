"""Every bad input raises the exception of its kind, with the service's code; the service
keeps running and the session keeps its state."""

import numpy as np
import pytest

import servo_client
from camera import Camera, config
from conftest import free_port


def steps(client, id):
    return client.state(id)["steps"]


def test_bad_measurements(client, session_id, service):
    client.create(config(session_id))
    camera = Camera(offset=(0.02, 0.0, 0.0))
    client.step(session_id, camera.points())
    before = client.state(session_id)

    refused = [
        (np.zeros((3, 2)), {}, "invalid_input"),  # the wrong point count
        (camera.points(), {"depths": [0.5, -1.0, 0.5, 0.5]}, "invalid_input"),  # a bad depth
        (camera.points(), {"velocity": [0, 0, 0, 0, 0, np.inf]}, "invalid_input"),
        (camera.points(), {"seq": 0}, "invalid_input"),  # a repeated seq
    ]
    for points, more, code in refused:
        with pytest.raises(servo_client.Rejected) as e:
            client.step(session_id, points, **more)
        assert e.value.code == code, e.value
        assert isinstance(e.value, servo_client.ServoError)
        assert e.value.message

    local = [
        (np.zeros((4, 3)), {}, "shape"),
        (np.zeros(8), {}, "dimension"),
        ([["a", "b"]] * 4, {}, "float"),
        (camera.points(), {"velocity": [0, 0, 0]}, "six numbers"),
        (camera.points(), {"timeout": -1.0}, "timeout"),
    ]
    for points, more, what in local:
        with pytest.raises((servo_client.InvalidArgument, TypeError, ValueError)):
            client.step(session_id, points, **more)

    with pytest.raises(servo_client.InvalidArgument, match="invalid session id"):
        client.step("no spaces allowed", camera.points())
    with pytest.raises(servo_client.UnknownSession) as e:
        client.step("nobody-here", camera.points())
    assert e.value.code == "unknown_session"

    assert service.alive()
    after = client.state(session_id)
    assert after["steps"] == before["steps"]
    assert after["depths"] == before["depths"]
    # And it goes on stepping.
    r = client.step(session_id, camera.points(), seq=1)
    assert r.status == "tracking"
    assert steps(client, session_id) == before["steps"] + 1


def test_bad_configurations_and_set_points(client, session_id):
    client.create(config(session_id))
    with pytest.raises(servo_client.InvalidArgument, match="unknown field"):
        client.configure(session_id, {**config(session_id), "no_such_field": 1})
    with pytest.raises(servo_client.Rejected) as e:
        client.configure(session_id, config(session_id, camera={"fx": -1, "fy": 800, "cx": 0, "cy": 0}))
    assert e.value.code == "invalid_config"
    with pytest.raises(servo_client.InvalidArgument):
        client.create("/no/such/file.toml")
    with pytest.raises(servo_client.InvalidArgument, match="no NaN"):
        client.set_setpoint(session_id, np.full((4, 2), np.nan))
    with pytest.raises(servo_client.InvalidArgument, match="points or tags"):
        client.set_setpoint(session_id)
    with pytest.raises(servo_client.Rejected) as e:
        client.set_setpoint(session_id, np.zeros((3, 2)))
    assert e.value.code == "invalid_input"
    assert client.state(session_id)["setpoint"] == config(session_id)["setpoint"]


def test_no_service():
    nobody = f"http://127.0.0.1:{free_port()}"
    with pytest.raises(servo_client.Unreachable) as e:
        servo_client.Client.http(nobody).list()
    assert e.value.code is None
    assert isinstance(e.value, ConnectionError)


def test_no_answer_in_time(service, session_id):
    # A zenoh client on a prefix no service serves: the step goes out, nothing answers.
    z = servo_client.Client.zenoh([service.zenoh], prefix="nobody-serves-this")
    with pytest.raises(servo_client.Timeout) as e:
        z.step(session_id, Camera().points(), timeout=0.3)
    assert isinstance(e.value, TimeoutError)
    z.close()
