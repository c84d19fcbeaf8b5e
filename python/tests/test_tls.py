"""HTTPS: a client that trusts the service's authority (`ca`) is served; one that does not
cannot reach it. The certificates are made here by the openssl command."""

import subprocess

import pytest

import servo_client
from camera import Camera, config
from conftest import Service


def openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def tls(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
            "-subj", "/CN=servo test authority", cwd=d)
    openssl("req", *ec, "-keyout", "server.key", "-out", "server.csr", "-subj", "/CN=127.0.0.1", cwd=d)
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\n")
    openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", "server.pem", "-days", "2", "-extfile", "ext.cnf", cwd=d)
    openssl("req", "-x509", *ec, "-keyout", "other.key", "-out", "other.pem", "-days", "2",
            "-subj", "/CN=another authority", cwd=d)
    s = Service("--tls-cert", str(d / "server.pem"), "--tls-key", str(d / "server.key"), scheme="https")
    yield s, d / "ca.pem"
    s.stop()


def test_https_with_the_services_authority(tls, session_id):
    service, ca = tls
    client = servo_client.Client.http(service.http, ca=ca)
    client.create(config(session_id))
    r = client.step(session_id, Camera(offset=(0.02, 0, 0)).points())
    assert r.status == "tracking"
    assert session_id in {s["id"] for s in client.list()["sessions"]}


def test_https_without_it_is_refused(tls):
    service, ca = tls
    with pytest.raises(servo_client.Unreachable):
        servo_client.Client.http(service.http, ca=ca.with_name("other.pem")).list()
    with pytest.raises(servo_client.InvalidArgument, match="authority"):
        servo_client.Client.http(service.http)
