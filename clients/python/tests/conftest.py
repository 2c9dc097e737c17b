"""Starts the real dronedar-server for the tests.

The binary is $DD_CLIENT_SERVER_BIN, else <repo>/target/debug/dronedar-server
(scripts/python-client-tests.sh builds it). onnxruntime is $ORT_DYLIB_PATH,
else the library `make setup` fetched into .cache/. The server reads every
DRONEDAR_* environment variable as configuration and refuses unknown keys,
so those are removed from its environment.
"""

from __future__ import annotations

import os
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from dronedar_client import Client, DronedarError

REPO_ROOT = Path(os.environ.get("DD_CLIENT_REPO_ROOT",
                                Path(__file__).resolve().parents[3]))
ORT_DEFAULT = REPO_ROOT / ".cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1"
PINHOLE_MODEL = REPO_ROOT / "models/pinhole-hfov50.onnx"
DEFAULT_MODEL = REPO_ROOT / "models/dronedar-default.onnx"

# The camera table every test server gets: the pinhole model ignores it
# (it is still listed in ModelInfo.camera_ids); the default model uses it.
# The class table sizes answers by class_id (both models take a span).
CAMERA_TABLE = """
[cameras.mast]
hfov_deg = 50.0
width = 640
height = 480

[classes.0]
name = "quad"
span_m = 0.25
span_spread = 0.2

[classes.4]
name = "fixed-wing"
span_m = 1.6
"""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """One dronedar-server process on 127.0.0.1 and a free port."""

    def __init__(self, model: Path, workdir: Path, extra_config: str = ""):
        self.binary = Path(os.environ.get("DD_CLIENT_SERVER_BIN",
                                          REPO_ROOT / "target/debug/dronedar-server"))
        ort = Path(os.environ.get("ORT_DYLIB_PATH", ORT_DEFAULT))
        for what, path in (("server binary (DD_CLIENT_SERVER_BIN)", self.binary),
                           ("onnxruntime (ORT_DYLIB_PATH)", ort), ("model", model)):
            if not path.is_file():
                pytest.fail(f"{what} not found: {path}; run scripts/python-client-tests.sh",
                            pytrace=False)
        self.model = model
        self.config = workdir / "server.toml"
        self.config.write_text(CAMERA_TABLE + extra_config, encoding="utf-8")
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("DRONEDAR_")}
        self.env["ORT_DYLIB_PATH"] = str(ort)
        self.log_path = workdir / "server.log"
        last_error = ""
        for _attempt in range(3):  # the free port may be taken before the server binds it
            self.port = _free_port()
            self.address = f"127.0.0.1:{self.port}"
            self._spawn()
            try:
                self._wait_serving(timeout=60.0)
                return
            except RuntimeError as e:
                last_error = str(e)
                self.stop()
        pytest.fail(f"dronedar-server did not start: {last_error}", pytrace=False)

    def _spawn(self) -> None:
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                [str(self.binary), "--config", str(self.config), "--model", str(self.model),
                 "--listen", self.address, "--metrics-listen", ""],
                env=self.env, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT)

    def kill(self) -> None:
        """SIGKILL, as the OOM killer or a node failure ends a process."""
        self.proc.kill()
        self.proc.wait()

    def start_again(self) -> None:
        """The same binary, config and port again (what Kubernetes does)."""
        self._spawn()
        self._wait_serving(timeout=60.0)

    def _wait_serving(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with Client(self.address) as client:
            while time.monotonic() < deadline:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"exited with {self.proc.returncode}:\n{self.log()}")
                try:
                    client.wait_until_serving(timeout=1.0)
                    return
                except DronedarError:
                    pass
        raise RuntimeError(f"not SERVING after {timeout} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")[-4000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture(scope="session")
def _workdir():
    with tempfile.TemporaryDirectory(prefix="dronedar-client-tests-") as d:
        yield Path(d)


def _server(model: Path, workdir: Path):
    d = workdir / model.stem
    d.mkdir()
    server = Server(model, d)
    yield server
    server.stop()


@pytest.fixture(scope="session")
def pinhole_server(_workdir):
    """The pinhole model (no focal length needed, ranges from box size only)."""
    yield from _server(PINHOLE_MODEL, _workdir)


@pytest.fixture(scope="session")
def default_server(_workdir):
    """The shipped default model (needs a focal length; looks at the pixels)."""
    yield from _server(DEFAULT_MODEL, _workdir)


@pytest.fixture()
def client(pinhole_server):
    with Client(pinhole_server.address, timeout=30) as c:
        yield c


@pytest.fixture()
def frame_rgb():
    """A 640×480 RGB test frame (seeded noise)."""
    return np.random.default_rng(17).integers(0, 256, (480, 640, 3), dtype=np.uint8)
