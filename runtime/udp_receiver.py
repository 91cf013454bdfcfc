"""The socket edge of the ADC stream: bind, receive datagrams, reassemble, queue frames.

A thread runs ``recv_into`` -> ``Reassembler.push`` -> ``FrameQueue.put``; drops decided by
the reassembler go to ``LinkStats``. Everything but the socket lives in pure modules.

Socket receive buffer: a radial frame of 16 Rx is 8 MiB, sent over about half a frame
period, so the receiver asks for ``rcvbuf_bytes`` (default 16 MiB) of kernel buffering.
Linux caps ``SO_RCVBUF`` at ``net.core.rmem_max`` (often 208 KiB, 4 MiB on this project's
CI hosts) unless the process has CAP_NET_ADMIN, in which case ``SO_RCVBUFFORCE`` is tried.
The effective size is logged and exposed as ``rcvbuf_effective``; when it is short, raise
the cap (``sysctl -w net.core.rmem_max=33554432``) or expect ``incomplete`` drops on bursts.
"""

from __future__ import annotations

import logging
import socket
import threading
import time

from deeperradar.hwconfig.errors import ConfigError
from deeperradar.hwconfig.udp_packets import MAX_DATAGRAM

from .frame_queue import FrameQueue
from .reassembly import AssembledFrame, FrameDrop, Reassembler, Result
from .stats import DropReason, LinkStats

log = logging.getLogger(__name__)

RMEM_MAX_PATH = "/proc/sys/net/core/rmem_max"
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_MISCONFIGURED = (DropReason.WRONG_RX, DropReason.WRONG_TX)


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


def _handle(results: list[Result], queue: FrameQueue[AssembledFrame], stats: LinkStats) -> None:
    for res in results:
        if isinstance(res, FrameDrop):
            stats.record_drop(res.reason, res.count)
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
    ) -> None:
        if not 0 <= port < 65536:
            raise ConfigError(f"UDP port must be in 0..65535, got {port}")
        self.reassembler = reassembler
        self.queue = queue
        self.stats = stats
        self._poll_s = poll_s
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.rcvbuf_effective = set_receive_buffer(self._sock, rcvbuf_bytes)
            self._sock.bind((host, port))
        except OSError as err:
            self._sock.close()
            raise ConfigError(f"cannot bind the ADC stream socket to {host}:{port}: {err}") from err
        self._sock.settimeout(poll_s)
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

    def _run(self) -> None:
        buf = bytearray(MAX_DATAGRAM + 1)  # +1 so an oversized datagram is seen as such
        view = memoryview(buf)
        next_expire = time.monotonic() + self._poll_s
        while not self._stop.is_set():
            try:
                n = self._sock.recv_into(buf)
            except TimeoutError:
                n = -1
            except OSError as err:
                if self._stop.is_set():
                    break
                log.error("ADC stream socket error: %s", err)
                time.sleep(self._poll_s)
                continue
            now_ns = time.time_ns()
            with self._lock:
                results = self.reassembler.push(view[:n], now_ns) if n >= 0 else []
                if time.monotonic() >= next_expire:
                    results += self.reassembler.expire(now_ns)
                    next_expire = time.monotonic() + self._poll_s
            if results:
                _handle(results, self.queue, self.stats)
