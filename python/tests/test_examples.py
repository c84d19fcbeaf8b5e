"""The examples run as written (against the test's service: its address in place of the
default one), and the README's example is quickstart.py, word for word."""

import os
import subprocess
import sys
import time

import pytest

from camera import Camera, config

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")
README = os.environ.get("SERVO_README")


def run(name, *args, timeout=60):
    return subprocess.run([sys.executable, os.path.join(EXAMPLES, name), *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.skipif(README is None, reason="SERVO_README names the repository's README")
def test_the_readme_shows_the_quickstart():
    with open(os.path.join(EXAMPLES, "quickstart.py")) as f:
        quickstart = f.read()
    with open(README) as f:
        assert quickstart in f.read()


def test_the_quickstart(service, tmp_path):
    with open(os.path.join(EXAMPLES, "quickstart.py")) as f:
        text = f.read()
    assert len(text.splitlines()) <= 10
    script = tmp_path / "quickstart.py"
    script.write_text(text.replace("http://127.0.0.1:8700", service.http))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("tracking move the camera with [")


@pytest.mark.parametrize("door", ["http", "zenoh"])
def test_the_closed_loop_example_converges(service, door):
    out = run("closed_loop.py", f"--{door}", service.http if door == "http" else service.zenoh)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("converged after"), out.stdout


def test_the_events_example(service, http, session_id):
    http.create(config(session_id))
    reader = subprocess.Popen(
        [sys.executable, os.path.join(EXAMPLES, "plot_events.py"), session_id,
         "--http", service.http, "--steps", "3", "--out", os.devnull],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    camera = Camera(offset=(0.02, 0.0, 0.0))
    end = time.monotonic() + 30
    while reader.poll() is None and time.monotonic() < end:
        camera.move(http.step(session_id, camera.points()).twist)
        time.sleep(0.02)
    out, err = reader.communicate(timeout=10)
    assert reader.returncode == 0, err
    lines = out.strip().splitlines()
    try:
        import matplotlib  # noqa: F401
        assert lines == [f"3 steps of {session_id} plotted in {os.devnull}"]
    except ImportError:
        assert len(lines) == 3 and all(" px " in line for line in lines), out
