"""Fixtures of the telemetry/viewer/operator tests: loopback Zenoh sessions, certificates."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from deploy.telemetry.zenoh_config import free_tcp_port, load_config, tcp_endpoint


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session, str]]:
    """A listening peer session (the robot) and a client connected to it, no scouting."""
    endpoint = tcp_endpoint(free_tcp_port())
    robot = zenoh.open(load_config(listen=[endpoint]))
    try:
        client = zenoh.open(load_config(mode="client", connect=[endpoint], listen=[]))
    except BaseException:
        robot.close()
        raise
    try:
        yield robot, client, endpoint
    finally:
        client.close()
        robot.close()


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="session")
def certs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A throw-away CA, a robot server certificate (127.0.0.1) and two client certificates.

    The second client certificate ("rogue") is signed by another CA.
    """
    d = tmp_path_factory.mktemp("pki")
    for ca in ("ca", "rogue-ca"):
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
                 "-nodes", "-keyout", f"{ca}-key.pem", "-out", f"{ca}.pem", "-days", "2",
                 "-subj", f"/CN=prong test {ca}", cwd=d)
    (d / "server.ext").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n"
                                  "basicConstraints=CA:FALSE\n")
    for name, ca in (("robot", "ca"), ("operator", "ca"), ("rogue", "rogue-ca")):
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                 "-keyout", f"{name}-key.pem", "-out", f"{name}.csr", "-subj", f"/CN={name}",
                 cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey",
                 f"{ca}-key.pem", "-CAcreateserial", "-out", f"{name}.pem", "-days", "2",
                 "-extfile", "server.ext", cwd=d)
    return {p.stem: p for p in d.glob("*.pem")}
