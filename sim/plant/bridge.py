"""Plant bridge: run a :class:`sim.plant.Plant` in another process, behind a TCP socket.

A controller (Python model, cocotb test, Verilator harness) drives a :class:`RemotePlant` exactly
as it would drive a :class:`~sim.plant.Plant` (``reset``, ``step``, ``true_counts``, ...); a
:class:`PlantServer` in another process runs the real plant. The same seed and inputs give the
same sensor sequence bit for bit, since all values cross the socket in their native binary form.

Protocol (version :data:`PROTOCOL_VERSION`, little-endian)
----------------------------------------------------------
Every message is a 12-byte header ``magic b"ADPB", type u8, 3 pad bytes, payload length u32``
followed by the payload. The client speaks first; the server answers every request once.

=========== ========================================== =====================================
request     payload                                    reply (payload)
=========== ========================================== =====================================
HELLO       version u16, PlantConfig as UTF-8 JSON     HELLO_OK (version u16, channels u8)
RESET       -                                          SAMPLE
STEP        volts: n x f64                             SAMPLE
CLOSE       -                                          CLOSE_OK (-), then the server exits
=========== ========================================== =====================================

``SAMPLE`` is ``time_s f64, counts n x i32, true_counts n x f64`` (the plant state after the
request). Any request can be answered by ``ERROR`` (UTF-8 message) instead: a version mismatch, a
bad configuration, a malformed message. The client raises :class:`PlantBridgeError` for an error
reply, a closed connection, or no reply within ``timeout_s``, so a dead or hung server fails the
caller within seconds instead of hanging it.

Start a server with ``python -m sim.plant.bridge --serve --port 0``: it prints ``PORT <n>`` on
stdout
once it listens, serves one client, and exits when that client closes, disconnects or stays
silent longer than ``--idle-timeout``. :func:`spawn_plant_server` does all this from Python.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import pathlib
import select
import socket
import struct
import subprocess
import sys
import time

import numpy as np

from gen import cli
from sim.plant.plant import Plant, PlantConfig

__all__ = [
    "PROTOCOL_VERSION",
    "PlantBridgeError",
    "PlantServer",
    "RemotePlant",
    "spawn_plant_server",
]

PROTOCOL_VERSION = 1

_MAGIC = b"ADPB"
_HEADER = struct.Struct("<4sB3xI")
_MAX_PAYLOAD = 1 << 20

HELLO, HELLO_OK, RESET, STEP, SAMPLE, CLOSE, CLOSE_OK, ERROR = 1, 2, 3, 4, 5, 6, 7, 8
_NAMES = {HELLO: "HELLO", HELLO_OK: "HELLO_OK", RESET: "RESET", STEP: "STEP", SAMPLE: "SAMPLE",
          CLOSE: "CLOSE", CLOSE_OK: "CLOSE_OK", ERROR: "ERROR"}

_PROJECT_ROOT = pathlib.Path(__file__).resolve().parents[2]


class PlantBridgeError(RuntimeError):
    """The plant server failed, closed the connection, stopped answering or refused a request."""


class _Closed(Exception):
    pass


def _send(sock: socket.socket, kind: int, payload: bytes = b"") -> None:
    sock.sendall(_HEADER.pack(_MAGIC, kind, len(payload)) + payload)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks, remaining = [], n
    while remaining:
        chunk = sock.recv(remaining)
        if not chunk:
            raise _Closed()
        chunks.append(chunk)
        remaining -= len(chunk)
    return b"".join(chunks)


def _recv(sock: socket.socket) -> tuple[int, bytes]:
    magic, kind, length = _HEADER.unpack(_recv_exact(sock, _HEADER.size))
    if magic != _MAGIC:
        raise ValueError(f"bad magic {magic!r} (expected {_MAGIC!r}): not a plant bridge peer")
    if length > _MAX_PAYLOAD:
        raise ValueError(f"payload of {length} bytes exceeds the {_MAX_PAYLOAD}-byte limit")
    return kind, _recv_exact(sock, length) if length else b""


def _config_to_json(config: PlantConfig) -> bytes:
    return json.dumps(dataclasses.asdict(config)).encode()


def _config_from_json(payload: bytes) -> PlantConfig:
    fields = json.loads(payload.decode())
    if "initial_counts" in fields and isinstance(fields["initial_counts"], list):
        fields["initial_counts"] = tuple(fields["initial_counts"])
    return PlantConfig(**fields)


class PlantServer:
    """Serves one :class:`RemotePlant` client with a :class:`~sim.plant.Plant`.

    Parameters
    ----------
    host : str
        Interface to listen on (loopback by default: the bridge has no authentication).
    port : int
        TCP port; 0 lets the OS choose (read it back from :attr:`port`).
    idle_timeout_s : float
        Give up waiting for a client, or for a client's next request, after this long: an
        orphaned server exits on its own.
    protocol_version : int
        Version this server speaks (only tests change it).

    Members
    -------
    port : int
        The port actually bound.
    plant : Plant or None
        The plant, once a client said HELLO.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, idle_timeout_s: float = 60.0,
                 protocol_version: int = PROTOCOL_VERSION):
        self._listener = socket.create_server((host, port))
        self.port = self._listener.getsockname()[1]
        self.idle_timeout_s = idle_timeout_s
        self.protocol_version = protocol_version
        self.plant: Plant | None = None

    def close(self) -> None:
        self._listener.close()

    def serve_one(self) -> None:
        """Accept one client and answer it until it closes, disconnects or goes idle."""
        self._listener.settimeout(self.idle_timeout_s)
        try:
            conn, _ = self._listener.accept()
        except TimeoutError:
            return
        with conn:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(self.idle_timeout_s)
            try:
                while self._answer(conn):
                    pass
            except (_Closed, TimeoutError, ConnectionError):
                pass
            except ValueError as error:  # malformed message: tell the client, then drop it
                with contextlib.suppress(OSError):
                    _send(conn, ERROR, str(error).encode())

    def _answer(self, conn: socket.socket) -> bool:
        kind, payload = _recv(conn)
        if kind == HELLO:
            if len(payload) < 2:
                raise ValueError("HELLO without a protocol version")
            (version,) = struct.unpack_from("<H", payload)
            if version != self.protocol_version:
                _send(conn, ERROR, (f"protocol version mismatch: client speaks {version}, "
                                    f"server speaks {self.protocol_version}").encode())
                return False
            try:
                self.plant = Plant(_config_from_json(payload[2:]))
            except (ValueError, TypeError) as error:
                _send(conn, ERROR, f"bad plant configuration: {error}".encode())
                return False
            self._n = self.plant.n_channels
            self._volts = struct.Struct(f"<{self._n}d")
            self._sample = struct.Struct(f"<d{self._n}i{self._n}d")
            _send(conn, HELLO_OK, struct.pack("<HB", self.protocol_version, self._n))
            return True
        if self.plant is None:
            raise ValueError(f"{_NAMES.get(kind, kind)} before HELLO")
        if kind == STEP:
            if len(payload) != self._volts.size:
                raise ValueError(f"STEP carries {len(payload)} bytes, expected {self._volts.size}")
            counts = self.plant.step(self._volts.unpack(payload))
            self._reply_sample(conn, counts)
            return True
        if kind == RESET:
            self._reply_sample(conn, self.plant.reset())
            return True
        if kind == CLOSE:
            _send(conn, CLOSE_OK)
            return False
        raise ValueError(f"unknown message type {kind}")

    def _reply_sample(self, conn, counts) -> None:
        plant = self.plant
        _send(conn, SAMPLE, self._sample.pack(plant.time_s, *counts.tolist(),
                                              *plant.true_counts.tolist()))


class RemotePlant:
    """Client of a :class:`PlantServer`, with the stepping API of :class:`~sim.plant.Plant`.

    Parameters
    ----------
    host, port : str, int
        Where the server listens.
    config : PlantConfig
        Configuration of the plant the server builds.
    timeout_s : float
        Longest wait for the connection and for each reply.
    protocol_version : int
        Version this client speaks (only tests change it).

    Members
    -------
    config : PlantConfig
    n_channels : int
    time_s : float
        Plant time after the last reset/step.
    true_counts : ndarray of float
        True slider positions (counts) after the last reset/step.
    server_process : subprocess.Popen or None
        The server's process when started by :func:`spawn_plant_server`.
    """

    def __init__(self, host: str, port: int, config: PlantConfig | None = None, *,
                 timeout_s: float = 3.0, protocol_version: int = PROTOCOL_VERSION):
        self.config = PlantConfig() if config is None else config
        self.timeout_s = timeout_s
        self.server_process: subprocess.Popen | None = None
        self._where = f"{host}:{port}"
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as error:
            raise PlantBridgeError(f"cannot connect to the plant server at {self._where}: "
                                   f"{error}") from error
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(timeout_s)
        payload = self._request(HELLO, struct.pack("<H", protocol_version)
                                + _config_to_json(self.config), HELLO_OK)
        version, n = struct.unpack("<HB", payload)
        if version != protocol_version:
            self._sock.close()
            raise PlantBridgeError(f"protocol version mismatch: client speaks {protocol_version}, "
                                   f"server at {self._where} answered {version}")
        if n != self.config.n_channels:
            raise PlantBridgeError(f"server plant has {n} channels, expected "
                                   f"{self.config.n_channels}")
        self.n_channels = n
        self._volts = struct.Struct(f"<{n}d")
        self._sample = struct.Struct(f"<d{n}i{n}d")
        self.time_s = 0.0
        self.true_counts = np.full(n, np.nan)

    def reset(self) -> np.ndarray:
        """Restart the remote plant; returns the sensor reading at time 0."""
        return self._unpack_sample(self._request(RESET, b"", SAMPLE))

    def step(self, volts) -> np.ndarray:
        """One control tick with ``volts`` (one per coil); returns the sensor counts."""
        volts = np.broadcast_to(np.asarray(volts, dtype=float), (self.n_channels,))
        return self._unpack_sample(self._request(STEP, self._volts.pack(*volts.tolist()), SAMPLE))

    def close(self) -> None:
        """Tell the server to finish, then drop the connection (idempotent)."""
        if self._sock.fileno() < 0:
            return
        with contextlib.suppress(PlantBridgeError, OSError):
            self._request(CLOSE, b"", CLOSE_OK)
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _unpack_sample(self, payload: bytes) -> np.ndarray:
        n = self.n_channels
        if len(payload) != self._sample.size:
            raise PlantBridgeError(f"SAMPLE of {len(payload)} bytes, expected {self._sample.size}")
        values = self._sample.unpack(payload)
        self.time_s = values[0]
        self.true_counts = np.array(values[1 + n:])
        return np.array(values[1:1 + n], dtype=np.int64)

    def _request(self, kind: int, payload: bytes, expect: int) -> bytes:
        name = _NAMES[kind]
        if self._sock.fileno() < 0:
            raise PlantBridgeError(f"{name} on a closed connection to {self._where}")
        try:
            _send(self._sock, kind, payload)
            reply, body = _recv(self._sock)
        except TimeoutError as error:
            self._sock.close()
            raise PlantBridgeError(f"plant server at {self._where} stopped answering: no reply "
                                   f"to {name} within {self.timeout_s} s") from error
        except (_Closed, ConnectionError) as error:
            self._sock.close()
            raise PlantBridgeError(f"plant server at {self._where} closed the connection "
                                   f"during {name} (did it die?)") from error
        except ValueError as error:
            self._sock.close()
            raise PlantBridgeError(f"malformed reply from {self._where}: {error}") from error
        if reply == ERROR:
            self._sock.close()
            raise PlantBridgeError(f"plant server at {self._where} refused {name}: "
                                   f"{body.decode(errors='replace')}")
        if reply != expect:
            self._sock.close()
            raise PlantBridgeError(f"plant server at {self._where} answered {name} with "
                                   f"{_NAMES.get(reply, reply)}, expected {_NAMES[expect]}")
        return body


@contextlib.contextmanager
def spawn_plant_server(config: PlantConfig | None = None, *, timeout_s: float = 3.0,
                       startup_timeout_s: float = 20.0, idle_timeout_s: float = 60.0):
    """Start ``python -m sim.plant.bridge --serve`` in a subprocess and yield a connected
    RemotePlant.

    The server process is ``remote.server_process``; on exit the client closes and the process is
    waited for (killed if it does not finish within a few seconds).
    """
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(_PROJECT_ROOT),
                                                      env.get("PYTHONPATH")]))
    process = subprocess.Popen(
        [sys.executable, "-m", "sim.plant.bridge", "--serve", "--port", "0",
         "--idle-timeout", str(idle_timeout_s)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=_PROJECT_ROOT)
    remote = None
    try:
        port = _read_port(process, startup_timeout_s)
        remote = RemotePlant("127.0.0.1", port, config, timeout_s=timeout_s)
        remote.server_process = process
        yield remote
    finally:
        if remote is not None:
            remote.close()
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        for stream in (process.stdout, process.stderr):
            stream.close()


def _read_port(process: subprocess.Popen, timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    line = b""
    while not line.endswith(b"\n"):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            process.kill()
            raise PlantBridgeError(f"plant server did not report its port within {timeout_s} s")
        ready, _, _ = select.select([process.stdout], [], [], remaining)
        if ready:
            byte = os.read(process.stdout.fileno(), 1)
            if not byte:
                process.wait()
                error = process.stderr.read().decode(errors="replace").strip()
                raise PlantBridgeError(f"plant server exited (code {process.returncode}) before "
                                       f"listening: {error[-2000:]}")
            line += byte
    text = line.decode().strip()
    if not text.startswith("PORT "):
        process.kill()
        raise PlantBridgeError(f"unexpected first line from the plant server: {text!r}")
    return int(text.split()[1])


def build_parser():
    parser = cli.Parser(prog="python -m sim.plant.bridge",
                        description="Serve a MuJoCo plant to one RemotePlant client.")
    parser.add_argument("--serve", action="store_true", required=True)
    parser.add_argument("--host", default="127.0.0.1", type=cli.pattern(
        r"[\w.:\-\[\]]+", "a host name or IP address", "127.0.0.1", "localhost"))
    parser.add_argument("--port", type=cli.int_range(0, 65535), default=0,
                        help="0: let the OS choose")
    parser.add_argument("--idle-timeout", type=cli.real_range(0.0, 86400.0, low_open=True),
                        default=60.0,
                        help="exit after this many seconds without a client or a request")
    return parser


def main(argv=None) -> int:
    return cli.run(build_parser(), _main, argv)


def _main(args) -> int:
    try:
        server = PlantServer(args.host, args.port, idle_timeout_s=args.idle_timeout)
    except OSError as exc:
        raise cli.UserError(f"--host {args.host} --port {args.port}: cannot listen there "
                            f"({exc}); choose another --port (0: any free one)") from exc
    print(f"PORT {server.port}", flush=True)
    try:
        server.serve_one()
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
