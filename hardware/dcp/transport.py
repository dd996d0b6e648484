"""Transports: how PDUs travel. UDP datagrams here, a framed serial link in serial_link.

A transport moves whole PDUs (bytes, no length prefix) and is driven by a selector:

    fileno()            the descriptor to wait on for input
    receive()           every PDU that has arrived, as (pdu, peer) pairs; never blocks
    send(pdu, peer)     send one PDU; returns False if it was dropped on purpose
    close()
    protocol            TransportProtocol.UDP_IPv4, or None for a point-to-point link,
                        where network information PDUs carry no address to act on

``tx_filter`` is the fault hook of the tests: a callable ``(pdu) -> bool`` consulted
before each send; returning False drops the PDU (and counts it in ``tx_dropped``).
"""
from __future__ import annotations

import errno
import socket
from dataclasses import dataclass
from typing import Callable, Optional, Protocol

from .constants import TransportProtocol

Address = tuple  # (host, port) for UDP; None on a point-to-point link
TxFilter = Optional[Callable[[bytes], bool]]

#: the largest UDP payload over IPv4 (65535 - 20 IP - 8 UDP)
MAX_UDP_PAYLOAD = 65507


class Transport(Protocol):
    protocol: TransportProtocol | None

    def fileno(self) -> int: ...

    def receive(self) -> list[tuple[bytes, object]]: ...

    def send(self, pdu: bytes, peer: object) -> bool: ...

    def close(self) -> None: ...


@dataclass
class TransportStats:
    """Counters of one transport."""

    sent: int = 0
    received: int = 0
    tx_dropped: int = 0     # dropped by tx_filter (fault injection)
    rx_errors: int = 0      # receive errors ignored (ICMP port unreachable, ...)
    rx_discarded: int = 0   # frames dropped by the link layer (bad CRC, framing)


class UdpTransport:
    """One UDP socket bound to ``address``; one PDU per datagram.

    Parameters
    ----------
    address : (host, port)
        Local address to bind; port 0 picks a free port (see ``local_address``).
    tx_filter : callable or None
        Fault hook, see the module docstring.
    """

    protocol = TransportProtocol.UDP_IPv4

    def __init__(self, address: tuple[str, int], *, tx_filter: TxFilter = None) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            self._sock.bind(address)
        except OSError as exc:
            self._sock.close()
            raise OSError(exc.errno, f"cannot bind UDP socket to {address[0]}:{address[1]}: "
                                     f"{exc.strerror}") from None
        self.tx_filter = tx_filter
        self.stats = TransportStats()

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def fileno(self) -> int:
        return self._sock.fileno()

    def receive(self) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        while True:
            try:
                data, peer = self._sock.recvfrom(MAX_UDP_PAYLOAD + 1)
            except BlockingIOError:
                return out
            except OSError as exc:
                # ICMP errors of earlier sends surface here on some systems: not fatal
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    self.stats.rx_errors += 1
                    continue
                raise
            self.stats.received += 1
            out.append((data, peer))

    def send(self, pdu: bytes, peer: tuple[str, int]) -> bool:
        if self.tx_filter is not None and not self.tx_filter(pdu):
            self.stats.tx_dropped += 1
            return False
        try:
            self._sock.sendto(pdu, peer)
        except OSError as exc:
            raise OSError(exc.errno, f"UDP send of {len(pdu)} bytes from "
                                     f"{self.local_address} to {peer} failed: "
                                     f"{exc.strerror}") from None
        self.stats.sent += 1
        return True

    def close(self) -> None:
        self._sock.close()

    def __repr__(self) -> str:
        try:
            where = "%s:%d" % self.local_address
        except OSError:
            where = "closed"
        return f"UdpTransport({where})"


class CaptureTransport:
    """A transport that writes every PDU it receives and sends to a text file, one line
    each: ``seconds  M->S|S->M  hex bytes`` (seconds on the monotonic clock since it was
    opened; M->S is what arrived, S->M what left), the format of hardware/PROTOCOL.md's
    captured session. For a slave: what a firmware author or a test sees on the wire."""

    def __init__(self, inner, path, *, flush_interval: float = 0.02) -> None:
        import time

        self.inner = inner
        self.protocol = inner.protocol
        self._file = open(path, "w", buffering=1 << 16)
        self._now = time.monotonic
        self._t0 = self._now()
        self._flush_every, self._flushed = flush_interval, self._t0

    def __getattr__(self, name):  # tx_filter, stats, local_address, ...
        return getattr(self.inner, name)

    def _write(self, direction: str, pdu: bytes) -> None:
        now = self._now()
        self._file.write(f"{now - self._t0:.6f}  {direction}  {pdu.hex(' ')}\n")
        if now - self._flushed >= self._flush_every or (pdu and pdu[0] < 0xF0):  # control PDUs at once
            self.flush()

    def flush(self) -> None:
        self._flushed = self._now()
        self._file.flush()

    def fileno(self) -> int:
        return self.inner.fileno()

    def receive(self):
        got = self.inner.receive()
        for pdu, _ in got:
            self._write("M->S", pdu)
        return got

    def send(self, pdu: bytes, peer) -> bool:
        sent = self.inner.send(pdu, peer)
        if sent is not False:
            self._write("S->M", pdu)
        return sent

    def close(self) -> None:
        try:
            self._file.close()
        finally:
            self.inner.close()
