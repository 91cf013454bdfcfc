"""The socket edge of the ADC stream: bind, receive datagrams, reassemble, queue frames.

A thread drains the socket into a ``DatagramBatch`` (``recvmmsg`` straight into one
preallocated buffer, up to ``batch_size`` datagrams in one system call, without blocking;
``recv_into`` per datagram where there is no ``recvmmsg``; once one datagram is
there it gathers bursts for at most ``linger_s``, 2 ms, so a paced sender still fills
batches of hundreds), hands the batch to
``Reassembler.push_batch`` (numpy: the headers parsed at once, a frame's payloads placed by
one copy) and puts complete frames on the ``FrameQueue``; drops decided by the reassembler
go to ``LinkStats``. When the socket is empty it waits in ``poll`` (at most ``poll_s``).
Everything but the socket lives in pure modules.

Source address: with ``radar`` set (the radar's IP, and its port when known), a datagram
from any other address is dropped unparsed and counted (datagrams ``foreign_source``);
a rate-limited warning says so (the first, then at most one summary per
``FOREIGN_LOG_S``). On one host every local process sends from 127.0.0.1, so only the
port tells the radar apart there; the frame MAC (``hwconfig.adc_auth``) is what holds
against a sender that forges the address.

Socket receive buffer: a radial frame of 16 Rx is 8 MiB, sent over about half a frame
period, so the receiver asks for ``rcvbuf_bytes`` (default 16 MiB) of kernel buffering.
Linux caps ``SO_RCVBUF`` at ``net.core.rmem_max`` (often 208 KiB, 4 MiB on this project's
CI hosts) unless the process has CAP_NET_ADMIN, in which case ``SO_RCVBUFFORCE`` is tried.
The effective size is logged and exposed as ``rcvbuf_effective``; when it is short, raise
the cap (``sysctl -w net.core.rmem_max=33554432``) or expect ``incomplete`` drops on bursts.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time

import numpy as np

from deeperradar.hwconfig.adc_auth import MacSource
from deeperradar.hwconfig.errors import ConfigError

from .datagram_batch import HAVE_RECVMMSG, DatagramBatch
from .frame_queue import FrameQueue
from .reassembly import AssembledFrame, FrameDrop, Reassembler, Result
from .stats import DropReason, LinkStats

log = logging.getLogger(__name__)

RMEM_MAX_PATH = "/proc/sys/net/core/rmem_max"
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_MISCONFIGURED = (DropReason.WRONG_RX, DropReason.WRONG_TX)
FOREIGN_LOG_S = 10.0  # at most one warning about foreign datagrams per this many seconds
RadarAddress = tuple[str, int | None]  # the radar's IP, and its source port (None: any)


def kernel_rmem_max() -> int | None:
    """The kernel's cap on SO_RCVBUF (``net.core.rmem_max``), None where unreadable."""
    try:
        with open(RMEM_MAX_PATH) as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def set_receive_buffer(sock: socket.socket, want: int) -> int:
    """Ask for ``want`` bytes of receive buffer; returns what the kernel granted (bytes)."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, want)
    # Linux reports twice the usable size (it reserves half for bookkeeping).
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2
    if got < want:
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, want)
            got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2
        except OSError:
            pass  # no CAP_NET_ADMIN: keep the capped size
    if got < want:
        log.warning(
            "UDP receive buffer is %d bytes, asked for %d (net.core.rmem_max=%s); "
            "raise it with sysctl -w net.core.rmem_max=%d",
            got,
            want,
            kernel_rmem_max(),
            2 * want,
        )
    return got


class RateLimit:
    """At most one log line per ``every_s`` about a count that may grow at an attacker's
    rate (the first occurrence is said at once): ``due(n)`` adds ``n`` and returns
    (total, added since the last line) when a line is due, else None."""

    def __init__(self, every_s: float = FOREIGN_LOG_S) -> None:
        self.every_s = every_s
        self.total = 0
        self._said = 0
        self._at: float | None = None

    def due(self, n: int, now: float | None = None) -> tuple[int, int] | None:
        self.total += n
        t = time.monotonic() if now is None else now
        if self._at is not None and t - self._at < self.every_s:
            return None
        line = (self.total, self.total - self._said)
        self._said, self._at = self.total, t
        return line


_UNAUTHENTICATED_LOG = RateLimit()


def _handle(results: list[Result], queue: FrameQueue[AssembledFrame], stats: LinkStats) -> None:
    for res in results:
        if isinstance(res, FrameDrop):
            stats.record_drop(res.reason, res.count)
            if res.reason == DropReason.UNAUTHENTICATED:
                line = _UNAUTHENTICATED_LOG.due(res.count)
                if line is not None:
                    log.warning("%d unauthenticated ADC frame(s) dropped (%d new): %s", *line,
                                res.detail)  # fmt: skip
                continue
            # another channel set is a radar that runs what it was not told: say so, but
            # not at the frame rate (the first, then every 100th)
            n = stats.drops[res.reason]
            if res.reason in _MISCONFIGURED and (n == 1 or n % 100 == 0):
                log.warning(
                    "frame %s refused (%s, %d so far): %s",
                    res.frame_counter,
                    res.reason,
                    n,
                    res.detail,
                )
            else:
                log.debug("frame %s dropped: %s (%s)", res.frame_counter, res.reason, res.detail)
        else:
            queue.put(res)


class UdpReceiver:
    """Thread that turns datagrams on ``host:port`` into complete frames on ``queue``."""

    def __init__(
        self,
        reassembler: Reassembler,
        queue: FrameQueue[AssembledFrame],
        stats: LinkStats,
        port: int = 0,
        host: str = "127.0.0.1",
        rcvbuf_bytes: int = 16 << 20,
        poll_s: float = 0.05,
        batch_size: int = 256,
        radar: RadarAddress | None = None,
        linger_s: float = 0.002,
    ) -> None:
        if not 0 <= port < 65536:
            raise ConfigError(f"UDP port must be in 0..65535, got {port}")
        self.reassembler = reassembler
        self.queue = queue
        self.stats = stats
        self.radar = radar
        self._foreign = RateLimit()  # datagrams dropped for their source address
        self._poll_s = poll_s
        self._linger_s = linger_s
        self._batch = DatagramBatch(batch_size)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.rcvbuf_effective = set_receive_buffer(self._sock, rcvbuf_bytes)
            self._sock.bind((host, port))
        except OSError as err:
            self._sock.close()
            raise ConfigError(f"cannot bind the ADC stream socket to {host}:{port}: {err}") from err
        self._sock.setblocking(False)  # drained until empty; waits happen in poll()
        self._fd = self._sock.fileno()
        self._lock = threading.Lock()  # guards the reassembler against set_expected
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); port 0 at construction picks a free one."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def set_expected(
        self, rx: list[int] | tuple[int, ...] | None, tx: list[int] | tuple[int, ...] | None = None
    ) -> None:
        """Frames must carry exactly these Rx, transmitted by exactly these Tx (None: all of
        the profile's), from now on (``rx`` None: drop all as not configured)."""
        with self._lock:
            self.reassembler.set_expected(rx, tx)

    def set_mac_key(self, key: MacSource | None) -> None:
        """Frames must carry a valid MAC under ``key`` from now on (None: no MAC check)."""
        with self._lock:
            self.reassembler.set_mac_key(key)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="udp-receiver", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread; frames still open are flushed as drops."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            _handle(self.reassembler.flush(), self.queue, self.stats)

    def close(self) -> None:
        self.stop()
        self._sock.close()

    def __enter__(self) -> UdpReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _fill(self, batch: DatagramBatch) -> None:
        """Receive what the socket holds into the batch's free slots (up to its capacity):
        one ``recvmmsg`` where the C library has it, else one ``recv_into`` per datagram."""
        if not HAVE_RECVMMSG:
            self._fill_one_by_one(batch)
            return
        start = batch.n
        while batch.receive(self._fd) and batch.n < batch.capacity:
            pass
        if self.radar is not None and batch.n > start:
            names = batch.names[start : batch.n].astype(np.int64)
            host, port = self.radar
            keep = np.all(names[:, 4:8] == np.frombuffer(socket.inet_aton(host), np.uint8), axis=1)
            keep &= names[:, 0] | names[:, 1] << 8 == socket.AF_INET
            if port is not None:
                keep &= names[:, 2] << 8 | names[:, 3] == port
            foreign = len(keep) - int(np.count_nonzero(keep))
            if foreign:
                batch.drop(keep, start)
                self._count_foreign(foreign)

    def _fill_one_by_one(self, batch: DatagramBatch) -> None:
        views, lengths, radar = batch.views, batch.lengths, self.radar
        n, foreign = batch.n, 0
        try:
            if radar is None:
                recv = self._sock.recv_into
                while n < batch.capacity:
                    lengths[n] = recv(views[n])
                    n += 1
            else:
                host, port = radar
                recvfrom = self._sock.recvfrom_into
                while n < batch.capacity:
                    size, addr = recvfrom(views[n])
                    if addr[0] != host or (port is not None and addr[1] != port):
                        foreign += 1
                        continue
                    lengths[n] = size
                    n += 1
        except BlockingIOError:
            pass  # the socket is empty
        finally:
            batch.n = n
            if foreign:
                self._count_foreign(foreign)

    @property
    def foreign(self) -> int:
        """Datagrams dropped for their source address."""
        return self._foreign.total

    def _count_foreign(self, n: int) -> None:
        self.stats.record_packets("foreign_source", n)
        line = self._foreign.due(n)
        if line is not None:
            log.warning(
                "%d datagram(s) from addresses other than the radar's %s dropped (%d new)",
                line[0],
                self.radar,
                line[1],
            )

    def _run(self) -> None:
        batch = self._batch
        poller = select.poll()
        poller.register(self._sock, select.POLLIN)
        next_expire = time.monotonic() + self._poll_s
        while not self._stop.is_set():
            batch.clear()
            try:
                if poller.poll(1e3 * self._poll_s):
                    self._fill(batch)
                    # A paced sender's datagrams come in bursts: gather a few of them (at most
                    # linger_s) so that the per-batch work is paid once per hundreds of datagrams.
                    t_end = time.monotonic() + self._linger_s
                    while batch.n < batch.capacity and (left := t_end - time.monotonic()) > 0:
                        if not poller.poll(1e3 * left):
                            break
                        self._fill(batch)
            except OSError as err:
                if self._stop.is_set():
                    break
                log.error("ADC stream socket error: %s", err)
                time.sleep(self._poll_s)  # what the batch holds so far is still placed
            now_ns = time.time_ns()
            with self._lock:
                results = (
                    self.reassembler.push_batch(batch.slots, batch.lengths[: batch.n], now_ns)
                    if batch.n
                    else []
                )
                if time.monotonic() >= next_expire:
                    results += self.reassembler.expire(now_ns)
                    next_expire = time.monotonic() + self._poll_s
            if results:
                _handle(results, self.queue, self.stats)
