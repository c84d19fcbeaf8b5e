"""Fixtures: a real servo-server on loopback (the binary in $SERVO_SERVER), and clients of
it over each door. Ports are free ones of this machine; multicast scouting is off."""

import os
import socket
import subprocess
import threading
import time

import pytest

import servo_client

SERVER = os.environ.get("SERVO_SERVER", "servo-server")
READY_WITHIN = 30.0  # s


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    """A servo-server process, stopped by stop()."""

    def __init__(self, *extra: str, scheme: str = "http"):
        self.http_port, self.zenoh_port = free_port(), free_port()
        self.http = f"{scheme}://127.0.0.1:{self.http_port}"
        self.zenoh = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.process = subprocess.Popen(
            [SERVER, "--http-listen", f"127.0.0.1:{self.http_port}",
             "--zenoh-listen", self.zenoh, "--multicast-scouting", "false", "--no-store", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "RUST_LOG": "warn"},
        )
        self.log = []
        ready = threading.Event()

        def read():
            for line in self.process.stdout:
                self.log.append(line)
                if "servo-server ready" in line:
                    ready.set()

        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(READY_WITHIN):
            self.stop()
            raise RuntimeError("servo-server did not start:\n" + "".join(self.log))

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self):
        self.process.kill()
        self.process.wait(10)


@pytest.fixture(scope="session")
def service():
    s = Service()
    yield s
    s.stop()


def connect(service: Service, door: str) -> servo_client.Client:
    if door == "http":
        return servo_client.Client.http(service.http)
    return servo_client.Client.zenoh([service.zenoh], compact=(door == "zenoh-compact"))


@pytest.fixture(params=["http", "zenoh", "zenoh-compact"])
def client(request, service):
    c = connect(service, request.param)
    yield c
    c.close()


@pytest.fixture
def http(service):
    c = servo_client.Client.http(service.http)
    yield c
    c.close()


_ids = iter(range(1_000_000))


@pytest.fixture
def session_id(request):
    """An id of its own for each test (and door)."""
    name = "".join(ch if ch.isalnum() else "-" for ch in request.node.name)[:50]
    return f"{name}-{next(_ids)}"


def wait_until(check, within: float = 5.0, every: float = 0.02):
    """Until check() is true, at most `within` s; its last value."""
    end = time.monotonic() + within
    while True:
        value = check()
        if value or time.monotonic() > end:
            return value
        time.sleep(every)
