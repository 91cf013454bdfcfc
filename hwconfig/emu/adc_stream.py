"""The emulated radar's ADC streamer: frames of the enabled Rx over UDP, at the frame rate.

A thread sends one frame record (``hwconfig.udp_packets``: 36-byte frame header + ADC in
the ``hwconfig.adc`` layout) per frame period as DCA1000-style datagrams to a loopback
address. Frames start on absolute deadlines (``t0 + k * period``), so work time never
accumulates as drift; a frame that would start more than one period late is skipped and
counted as an overrun. Within a frame the datagrams are paced at ``link_rate_bps`` (the
DCA1000 capture card's gigabit Ethernet by default) but over at most ``send_fraction`` of
the period, instead of bursting 8 MiB into the receiver's socket buffer at once.

The sequence number, byte count and frame counter run on for the life of the streamer
(across ``stop()``/``start()``), so a receiver sees one continuous stream; a radar reboot
shows up as a pause and, until the host re-pushes it, the default channel set.

Frames of a replay (a source with ``cache_key``) are sealed once -- read, CRC-32 computed,
copied behind a header -- and cycled: each later send of the same source frame only packs
a new 36-byte header (counter, timestamp) over the cached record's head. The first frames
that fit in ``record_cache_bytes`` are kept (no eviction: a replay loops); a change of the
channel set starts the cache afresh. The bytes on the wire are the same; what it saves is the
emulator's CPU per frame (at radial 16 Rx, 8 MiB per frame: the CRC and the copy), which a
real radar does not spend on the host's cores.

A source frame that cannot be read (a damaged replay file) is skipped, not retried: its
period passes without a frame and the frame counter does not advance. After
``max_source_errors`` unreadable frames in a row the streamer gives up (``failure`` says
why) and stops, so a dead source is a silent radar the runtime's watchdog reports, not a
loop that retries one file forever.

Every frame header carries the Rx in the frame and the Tx that transmitted it, as the
source reports them (``AdcSource.transmitters``: the enabled Tx for the simulator, the
recorded ones for a replay), never merely the configured set.

With SecOC on, the emulator hands the streamer its session's ADC key (``set_mac``,
``hwconfig.adc_auth``): every frame then carries FLAG_MAC and the MAC trailer, computed per
send (the header, and so the tag, is new each time; a cached record keeps room for it).

Fault injection for tests (``StreamFaults``, seeded): drop, duplicate or reorder
datagrams, send chosen frames with one Rx missing, or transmitted by another Tx set (one
Tx fewer, or one more when a single Tx is enabled); the header tells the truth, so a
receiver sees a mask other than the one it configured.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field, replace
from typing import TypeVar

import numpy as np

from ..adc_auth import MAC_NBYTES, MacSource
from ..errors import ConfigError, FrameError
from ..geometry import validate_rx
from ..profile import Profile
from ..udp_packets import (
    BYTE_COUNT_MOD,
    FLAG_MAC,
    FRAME_HEADER_NBYTES,
    SEQ_MOD,
    FrameHeader,
    frame_record,
    indices_to_mask,
    iter_packets,
    pack_frame_header,
    parse_frame_header,
)
from .adc_sources import AdcSource, ReplaySource, SimulatedSource

__all__ = ["AdcStreamer", "ReplaySource", "SimulatedSource", "StreamFaults", "inject_faults"]

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(frozen=True)
class StreamFaults:
    """Seeded transport faults: per-datagram probabilities and frames with a wrong Rx set."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_depth: int = 8  # a reordered datagram is sent up to this many datagrams late
    wrong_rx_frames: frozenset[int] = field(default_factory=frozenset)  # frame counters
    wrong_tx_frames: frozenset[int] = field(default_factory=frozenset)  # frame counters
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ConfigError(f"StreamFaults.{name} must be a probability, got {p}")
        if self.reorder_depth < 1:
            raise ConfigError(f"StreamFaults.reorder_depth must be >= 1, got {self.reorder_depth}")

    @property
    def any_packet_fault(self) -> bool:
        return self.drop > 0 or self.duplicate > 0 or self.reorder > 0


def inject_faults(items: Sequence[T], faults: StreamFaults, rng: np.random.Generator) -> list[T]:
    """The order in which ``items`` go on the wire under ``faults``: some dropped, some sent
    twice, some moved up to ``reorder_depth`` places later."""
    n = len(items)
    keep = rng.random(n) >= faults.drop
    dup = rng.random(n) < faults.duplicate
    late = rng.random(n) < faults.reorder
    shift = rng.integers(1, faults.reorder_depth + 1, size=n)
    # Sort key: position, plus a delay for reordered items; ties keep the original order.
    keys: list[tuple[float, int, T]] = []
    for i in range(n):
        if not keep[i]:
            continue
        pos = i + (float(shift[i]) + 0.5 if late[i] else 0.0)
        keys.append((pos, len(keys), items[i]))
        if dup[i]:
            keys.append((pos + 0.25, len(keys), items[i]))
    keys.sort(key=lambda k: (k[0], k[1]))
    return [k[2] for k in keys]


def _loopback(host: str) -> str:
    if host == "localhost":
        return "127.0.0.1"
    try:
        addr = ipaddress.ip_address(host)
    except ValueError as err:
        raise ConfigError(f"ADC stream destination must be a loopback IP, got {host!r}") from err
    if not addr.is_loopback:
        raise ConfigError(f"the emulated radar streams on loopback only, got {host!r}")
    return host


class AdcStreamer:
    """Thread that streams frames of the enabled Rx to ``dest`` at ``profile.frame_rate_hz``."""

    def __init__(
        self,
        profile: Profile,
        source: AdcSource,
        dest: tuple[str, int],
        *,
        rx: Sequence[int] | None = None,
        tx: Sequence[int] | None = None,
        faults: StreamFaults | None = None,
        send_fraction: float = 0.5,
        link_rate_bps: float = 1e9,
        sndbuf_bytes: int = 4 << 20,
        max_source_errors: int = 8,
        record_cache_bytes: int = 256 << 20,
    ) -> None:
        if source.profile.hash != profile.hash:
            raise ConfigError(
                f"source runs profile {source.profile.name!r} ({source.profile.hash}), "
                f"streamer {profile.name!r} ({profile.hash})"
            )
        if not 0.0 < send_fraction <= 1.0:
            raise ConfigError(f"send_fraction must be in (0, 1], got {send_fraction}")
        if not link_rate_bps > 0:
            raise ConfigError(f"link_rate_bps must be positive, got {link_rate_bps}")
        if max_source_errors < 1:
            raise ConfigError(f"max_source_errors must be >= 1, got {max_source_errors}")
        host, port = dest
        if not 0 < port < 65536:
            raise ConfigError(f"ADC stream destination port must be in 1..65535, got {port}")
        self.profile = profile
        self.source = source
        self.dest = (_loopback(host), port)
        self.faults = faults or StreamFaults()
        self.send_fraction = send_fraction
        self.link_rate_bps = link_rate_bps
        self._rng = np.random.default_rng(self.faults.seed)
        self._lock = threading.Lock()
        self._rx: tuple[int, ...] = tuple(validate_rx(profile, rx))
        self._tx: tuple[int, ...] = self._check_tx(tx)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, sndbuf_bytes)
        self._sock.bind((self.dest[0], 0))  # a fixed source: the receiver knows the radar by it
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self._seq = 0
        self._byte = 0
        self._frames = 0  # frames sent: the next header's frame counter
        self._index = 0  # the source frame to send next (runs ahead past unreadable ones)
        self.max_source_errors = max_source_errors
        self.packets_sent = 0
        self.bytes_sent = 0
        self.overruns = 0
        self.send_errors = 0
        self.source_errors = 0
        self._failed_in_a_row = 0
        self.failure: str | None = None  # why the streamer gave up, once it has
        self._t0_ns = 0
        self._stop_ns = 0
        self.record_cache_bytes = record_cache_bytes
        # sealed records of replay frames: cache key -> (record, the ADC bytes' CRC-32)
        self._records: dict[Hashable, tuple[bytearray, int]] = {}
        self._cached_bytes = 0
        self._cached_for: tuple[tuple[int, ...], tuple[int, ...], bool] | None = None
        self._mac: MacSource | None = None

    def set_mac(self, mac: MacSource | None) -> None:
        """Seal every frame with a MAC under ``mac.current()`` from the next frame on (while
        it is None, no session: frames go out without one); None: no MAC."""
        self._mac = mac

    def _check_tx(self, tx: Sequence[int] | None) -> tuple[int, ...]:
        out = tuple(range(self.profile.n_tx)) if tx is None else tuple(int(t) for t in tx)
        if (
            not out
            or sorted(set(out)) != list(out)
            or not 0 <= out[0] <= out[-1] < self.profile.n_tx
        ):
            raise ConfigError(f"Tx must be ascending, distinct, in 0..{self.profile.n_tx - 1}")
        return out

    # ----------------------------------------------------------------- control
    def set_channels(self, rx: Sequence[int] | None, tx: Sequence[int] | None = None) -> None:
        """Stream these Rx (ascending) with these Tx from the next frame on (None: all)."""
        new_rx, new_tx = tuple(validate_rx(self.profile, rx)), self._check_tx(tx)
        with self._lock:
            self._rx, self._tx = new_rx, new_tx
        log.info("ADC stream channels: rx=%s tx=%s", list(new_rx), list(new_tx))

    @property
    def channels(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """The (rx, tx) being streamed."""
        with self._lock:
            return self._rx, self._tx

    @property
    def source_address(self) -> tuple[str, int]:
        """The (IP, port) every datagram comes from: the radar's address for a receiver."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def frame_counter(self) -> int:
        """Frames sent so far (the counter the next frame header will carry)."""
        return self._frames

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Start streaming (no-op when already running); counters continue from before."""
        if self._closed:
            raise ConfigError("AdcStreamer is closed")
        if self.failure is not None:
            raise FrameError(f"ADC streamer failed: {self.failure}")
        if self.running:
            return
        self._stop.clear()
        self._t0_ns = time.monotonic_ns()  # the first deadline: taken here, not in the thread
        self._thread = threading.Thread(target=self._run, name="adc-streamer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop after the frame in flight; returns when the thread has ended."""
        self._stop_ns = time.monotonic_ns()
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join()

    def close(self) -> None:
        self.stop()
        if not self._closed:
            self._closed = True
            self._sock.close()

    def __enter__(self) -> AdcStreamer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- thread
    def _run(self) -> None:
        # Every frame period from start() to stop() is accounted: a frame sent, an unreadable
        # source frame (source_errors) or an overrun, so sent + overruns + source_errors is
        # the number of deadlines in [start, stop], however the thread was scheduled.
        period_ns = round(1e9 / self.profile.frame_rate_hz)
        deadline = self._t0_ns
        while not self._stop.is_set():
            self._send_frame(deadline, period_ns)
            deadline += period_ns
            now = time.monotonic_ns()
            if self._stop.is_set():
                now = min(now, self._stop_ns)
            if now - deadline > period_ns:
                skipped = (now - deadline) // period_ns
                self.overruns += int(skipped)
                deadline += skipped * period_ns
                log.warning("ADC streamer fell %d frame(s) behind; skipping them", skipped)
            self._stop.wait(max(0.0, (deadline - now) / 1e9))
        if self._stop_ns >= deadline:  # deadlines that passed before stop() while not running
            self.overruns += int((self._stop_ns - deadline) // period_ns + 1)

    def _send_frame(self, t0_ns: int, period_ns: int) -> None:
        rx, tx = self.channels
        counter = self._frames % SEQ_MOD
        if counter in self.faults.wrong_rx_frames:
            rx = rx[:-1] if len(rx) > 1 else tuple(sorted({rx[0], (rx[0] + 1) % self.profile.n_rx}))
        if counter in self.faults.wrong_tx_frames:
            tx = tx[:-1] if len(tx) > 1 else tuple(sorted({tx[0], (tx[0] + 1) % self.profile.n_tx}))
        index = self._index
        self._index += 1  # an unreadable source frame is skipped, never retried
        key = self._cache_key(index, rx, tx, counter)
        mac_key = self._mac.current() if self._mac is not None else None
        if key is not None and (rx, tx, mac_key is not None) != self._cached_for:
            self._records.clear()  # new channels or MAC on/off: new records
            self._cached_bytes, self._cached_for = 0, (rx, tx, mac_key is not None)
        cached = self._records.get(key) if key is not None else None
        if cached is None:
            try:
                adc = self.source.frame(index, rx, tx)
            except FrameError as err:
                self._source_failed(index, err)
                return
        self._failed_in_a_row = 0
        header = FrameHeader(
            frame_counter=counter,
            rx_mask=indices_to_mask(rx),
            tx_mask=indices_to_mask(self.source.transmitters(tx)),  # what really transmitted
            adc_nbytes=len(cached[0]) - FRAME_HEADER_NBYTES - (MAC_NBYTES if mac_key else 0)
            if cached
            else len(adc),
            profile_id=self.profile.profile_id,
            timestamp_ns=time.time_ns(),
        )
        record: bytes | bytearray
        if cached is not None:  # the same source frame again: only the header is new
            record, crc = cached
            flags = FLAG_MAC if mac_key is not None else 0
            head = pack_frame_header(replace(header, adc_crc32=crc, flags=flags))
            record[:FRAME_HEADER_NBYTES] = head
            if mac_key is not None:
                view = memoryview(record)
                record[-MAC_NBYTES:] = mac_key.tag(head, view[FRAME_HEADER_NBYTES:-MAC_NBYTES])
        else:
            record = frame_record(header, adc, mac_key)
            if key is not None and self._cached_bytes + len(record) <= self.record_cache_bytes:
                record = bytearray(record)
                self._remember(key, record)
        packets = list(iter_packets(record, self._seq, self._byte))
        self._seq = (self._seq + len(packets)) % SEQ_MOD
        self._byte = (self._byte + len(record)) % BYTE_COUNT_MOD
        self._frames += 1
        if self.faults.any_packet_fault:
            packets = inject_faults(packets, self.faults, self._rng)
        wire_ns = 8e9 * len(record) / self.link_rate_bps
        self._send_paced(packets, t0_ns, min(wire_ns, period_ns * self.send_fraction))

    def _cache_key(
        self, index: int, rx: tuple[int, ...], tx: tuple[int, ...], counter: int
    ) -> Hashable | None:
        """The record cache's key for this send; None where the source has no stable frames
        (a simulation) or the frame is a fault-injected one."""
        cache_key = getattr(self.source, "cache_key", None)
        if (
            cache_key is None
            or counter in self.faults.wrong_rx_frames | self.faults.wrong_tx_frames
        ):
            return None
        return (cache_key(index, rx), tx)

    def _remember(self, key: Hashable, record: bytearray) -> None:
        # No eviction: a replay is sent in a loop, where keeping the first frames that fit
        # serves every round (an LRU would evict each frame just before its next turn).
        sealed = parse_frame_header(record)
        assert sealed is not None  # frame_record() just wrote it
        self._records[key] = (record, sealed.adc_crc32)
        self._cached_bytes += len(record)

    @property
    def cached_records(self) -> tuple[int, int]:
        """(records, bytes) held by the replay record cache."""
        return len(self._records), self._cached_bytes

    def _source_failed(self, index: int, err: FrameError) -> None:
        self.source_errors += 1
        self._failed_in_a_row += 1
        log.error("ADC source failed on frame %d (skipped): %s", index, err)
        if self._failed_in_a_row >= self.max_source_errors:
            self.failure = f"{self._failed_in_a_row} source frames in a row unreadable, last: {err}"
            log.error("ADC streamer stops: %s", self.failure)
            self._stop_ns = time.monotonic_ns()
            self._stop.set()

    def _send_paced(
        self, packets: list[tuple[bytes, memoryview]], t0_ns: int, window_ns: float
    ) -> None:
        burst = 32
        n = len(packets)
        for i in range(0, n, burst):
            target = t0_ns + window_ns * i / n
            wait = (target - time.monotonic_ns()) / 1e9
            # After stop() the frame in flight still goes out whole (unpaced): a radar never
            # emits half a frame.
            if wait > 0 and not self._stop.is_set():
                self._stop.wait(wait)
            for head, payload in packets[i : i + burst]:
                try:
                    self.bytes_sent += self._sock.sendmsg([head, payload], [], 0, self.dest)
                    self.packets_sent += 1
                except OSError as err:
                    self.send_errors += 1
                    if self.send_errors == 1 or self.send_errors % 1000 == 0:
                        log.warning(
                            "ADC datagram send failed (%d so far): %s", self.send_errors, err
                        )
