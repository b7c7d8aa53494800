"""The serial endpoints of the simulated board's UART: a pseudo terminal (:class:`PtyEndpoint`)
and a TCP listener for pyserial's ``socket://`` URL (:class:`SocketEndpoint`). A client may come
and go: while none is connected, the board's replies are dropped (as on an unplugged cable)."""

import errno
import ipaddress
import os
import socket
import tty

__all__ = ["PtyEndpoint", "SocketEndpoint", "is_loopback"]


class PtyEndpoint:
    """A pseudo terminal: the simulation holds the master side, a client opens ``name``.

    The slave side is put in raw mode (no echo, no line editing: bytes pass unchanged) and
    closed again: reading the master then fails with EIO exactly while no client has it open,
    which is how a client's coming and going is seen.
    """

    kind = "pty"

    def __init__(self):
        self._master, slave = os.openpty()
        self.name = os.ttyname(slave)
        tty.setraw(slave)
        os.close(slave)
        os.set_blocking(self._master, False)
        self.connected = False
        self.dropped_bytes = 0

    @property
    def url(self):
        return self.name

    def read(self):
        """Bytes from the client (non-blocking; empty when none)."""
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            self.connected = True
            return b""
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self.connected = False
            return b""
        self.connected = True
        return data

    def write(self, data):
        if not self.connected:
            self.dropped_bytes += len(data)
            return
        try:
            sent = os.write(self._master, data)
        except (BlockingIOError, OSError):
            sent = 0
        self.dropped_bytes += len(data) - sent

    def close(self):
        os.close(self._master)


class SocketEndpoint:
    """A TCP listener for pyserial's ``socket://`` URL; one client at a time."""

    kind = "socket"

    def __init__(self, bind="127.0.0.1", port=0):
        self._listener = socket.create_server((bind, port))
        self._listener.setblocking(False)
        self.bind = bind
        self.port = self._listener.getsockname()[1]
        self._client = None
        self.dropped_bytes = 0

    @property
    def url(self):
        host = "localhost" if self.bind in ("127.0.0.1", "localhost") else self.bind
        return f"socket://{host}:{self.port}"

    @property
    def connected(self):
        return self._client is not None

    def poll_accept(self):
        """Take a waiting client if there is none; a second one is refused (closed)."""
        try:
            conn, _ = self._listener.accept()
        except BlockingIOError:
            return
        if self._client is not None:
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = conn

    def read(self):
        if self._client is None:
            return b""
        try:
            data = self._client.recv(65536)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:                      # orderly close or reset: wait for the next client
            self._client.close()
            self._client = None
        return data

    def write(self, data):
        if self._client is None:
            self.dropped_bytes += len(data)
            return
        try:
            sent = self._client.send(data)
        except (BlockingIOError, OSError):
            sent = 0
        self.dropped_bytes += len(data) - sent

    def close(self):
        if self._client is not None:
            self._client.close()
        self._listener.close()


def is_loopback(host):
    """Whether every address ``host`` resolves to is a loopback address."""
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    return all(ipaddress.ip_address(info[4][0]).is_loopback for info in infos)
