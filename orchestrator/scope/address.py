"""Where the scope serves: ``[HOST:]PORT``, checked and bound before any work starts.

The page can stop a rig, so it is served on the loopback interface (127.0.0.1) unless
told otherwise; another address needs ``remote=True`` (the command line's
``--scope-remote``) and is then served only to requests that carry a random token (in
the URL printed, then in a cookie). The socket is bound here, in the command's own
process, so a port in use or an address that is not this machine's is one line and exit
status 2 before anything is loaded; the server process is handed the bound socket.
"""
from __future__ import annotations

import errno
import ipaddress
import secrets
import socket
from dataclasses import dataclass

from orchestrator.cosim.errors import UsageError

__all__ = ["Address", "parse_address", "bind"]

DEFAULT_HOST = "127.0.0.1"


@dataclass(frozen=True)
class Address:
    """A bound listening socket, where it listens, and the token it asks for (if any)."""

    sock: socket.socket
    host: str
    port: int
    token: str | None  # None on loopback

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    @property
    def loopback(self) -> bool:
        return self.token is None


def parse_address(text: str, option: str = "--scope") -> tuple[str, int]:
    """``"8080"``, ``"HOST:8080"``, ``"[::1]:8080"`` -> (host, port); port 0 is a free one."""
    text = str(text).strip()
    host, sep, port = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    elif host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UsageError(f"{option} {text!r}: give [HOST:]PORT with a port in 0..65535 (0: a free one), "
                         f"e.g. {option} 8050 or {option} 127.0.0.1:8050")
    return host, int(port)


def _resolve(host: str, port: int, option: str, text: str):
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise UsageError(f"{option} {text}: {host!r} is not an address of this machine "
                         f"({getattr(exc, 'strerror', None) or exc})") from None
    family, _, _, _, sockaddr = next((i for i in infos if i[0] == socket.AF_INET), infos[0])
    return family, sockaddr


def bind(text: str, *, remote: bool = False, option: str = "--scope", remote_flag: str = "--scope-remote") -> Address:
    """Parse, check and bind ``[HOST:]PORT`` (a UsageError, one line, on anything wrong)."""
    host, port = parse_address(text, option)
    family, sockaddr = _resolve(host, port, option, text)
    loopback = ipaddress.ip_address(sockaddr[0].split("%")[0]).is_loopback
    if not loopback and not remote:
        raise UsageError(f"{option} {text}: {sockaddr[0]} is reachable from other machines and the page can stop "
                         f"the run; add {remote_flag} to serve it there (with a random token in its URL), or "
                         "use 127.0.0.1")
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # not a second listener: only TIME_WAIT
        sock.bind(sockaddr)
        sock.listen(64)
    except OSError as exc:
        sock.close()
        raise UsageError(f"{option} {text}: {_bind_error(exc)}") from None
    sock.setblocking(False)
    return Address(sock, sockaddr[0], sock.getsockname()[1], None if loopback else secrets.token_urlsafe(18))


def _bind_error(exc: OSError) -> str:
    if exc.errno == errno.EADDRINUSE:
        return "the port is in use; choose another (0: a free one)"
    if exc.errno == errno.EADDRNOTAVAIL:
        return "not an address of this machine"
    if exc.errno == errno.EACCES:
        return "ports below 1024 need root; choose a port of 1024 or more"
    return exc.strerror or str(exc)
