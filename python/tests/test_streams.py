"""Live results and events, as iterators and as async iterators."""

import asyncio

import numpy as np
import pytest

import servo_client
from camera import Camera, config

WITHIN = 10.0  # s: the most any wait here takes


def test_results_come_as_they_are_produced(client, session_id):
    client.create(config(session_id))
    results = client.subscribe(session_id)
    camera = Camera(offset=(0.02, 0.0, 0.0))
    sent = [client.step(session_id, camera.points(), seq=s) for s in (10, 11, 12)]
    got = [next(results) for _ in sent]
    assert [r.seq for r in got] == [10, 11, 12]
    for mine, streamed in zip(sent, got):
        np.testing.assert_array_equal(mine.twist, streamed.twist)
        assert streamed.session == session_id


def test_results_as_an_async_iterator(client, session_id):
    client.create(config(session_id))
    results = client.subscribe(session_id)
    camera = Camera(offset=(0.0, 0.02, 0.0))

    async def main():
        await asyncio.to_thread(client.step, session_id, camera.points(), seq=3)
        await asyncio.to_thread(client.step, session_id, camera.points(), seq=4)
        seen = []
        async for r in results:
            seen.append(r.seq)
            if len(seen) == 2:
                break
        return seen

    assert asyncio.run(asyncio.wait_for(main(), WITHIN)) == [3, 4]


def test_a_refused_measurement_is_in_the_stream_too(client, session_id):
    client.create(config(session_id))
    results = client.subscribe(session_id)
    with pytest.raises(servo_client.Rejected):
        client.step(session_id, np.zeros((3, 2)), seq=1)
    r = next(results)
    assert r.status == "rejected"
    assert r.to_dict()["error"]["code"] == "invalid_input"
    np.testing.assert_array_equal(r.twist, np.zeros(6))


def test_events_over_http(http, session_id):
    http.create(config(session_id))
    events = http.events(session_id)
    first = next(events)
    assert first.name == "session"
    assert first.data["id"] == session_id
    http.step(session_id, Camera(offset=(0.01, 0, 0)).points(), seq=5)
    step = next(e for e in events if e.name == "step")
    assert step.data["measurement"]["seq"] == 5
    assert step.data["result"]["status"] == "tracking"

    async def deleted():
        http.delete(session_id)
        async for e in events:
            if e.name == "deleted":
                return e.name

    assert asyncio.run(asyncio.wait_for(deleted(), WITHIN)) == "deleted"


def test_events_need_the_http_door(service, session_id):
    z = servo_client.Client.zenoh([service.zenoh])
    z.create(config(session_id))
    with pytest.raises(servo_client.InvalidArgument, match="HTTP door"):
        z.events(session_id)
    z.close()


def test_a_wait_releases_the_gil(client, session_id):
    """While one thread waits on the service, another runs Python code."""
    import threading
    import time

    client.create(config(session_id))
    results = client.subscribe(session_id)
    counted = [0]
    done = threading.Event()

    def count():
        while not done.is_set():
            counted[0] += 1

    other = threading.Thread(target=count)
    other.start()
    time.sleep(0.05)
    before = counted[0]
    ended, item = results._poll(0.5)  # nothing is stepped: waits the whole 0.5 s
    during = counted[0] - before
    done.set()
    other.join(5)
    assert (ended, item) == (False, None)
    # Were the GIL held through the wait, the counting thread could not run during it at all
    # (this thread holds the GIL from `before` to `during` but for the wait).
    assert during > 10_000, during
