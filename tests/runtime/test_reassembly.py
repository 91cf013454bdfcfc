"""Frame reassembly by byte count: loss, duplicates, reordering, wrong Rx, full accounting."""

from __future__ import annotations

import numpy as np
import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes
from deeperradar.hwconfig.emu.adc_stream import StreamFaults, inject_faults
from deeperradar.hwconfig.udp_packets import (
    MAX_PAYLOAD,
    PACKET_HEADER,
    FrameHeader,
    frame_record,
    indices_to_mask,
    packetize,
    parse_packet,
)
from deeperradar.runtime.reassembly import AssembledFrame, FrameDrop, Reassembler, Result
from deeperradar.runtime.stats import DropReason, LinkStats

MINI = load_profile("mini")
RX = (0, 3, 9)
ALL_TX = indices_to_mask(list(range(12)))


def make_stream(
    n_frames: int, rx_of: dict[int, tuple[int, ...]] | None = None, seed: int = 0, **kw: int
) -> tuple[list[list[bytes]], list[bytes]]:
    """Datagrams per frame and each frame's ADC bytes, as the streamer would send them."""
    rng = np.random.default_rng(seed)
    seq, byte = kw.get("seq", 0), kw.get("byte", 0)
    packets, adcs = [], []
    for c in range(n_frames):
        rx = (rx_of or {}).get(c, RX)
        adc = rng.integers(0, 256, frame_nbytes(MINI, len(rx)), dtype=np.uint8).tobytes()
        h = FrameHeader(c, indices_to_mask(rx), ALL_TX, len(adc), MINI.profile_id, 10**6 * seed + c)
        rec = frame_record(h, adc)
        pk = packetize(rec, seq, byte)
        seq, byte = seq + len(pk), byte + len(rec)
        packets.append(pk)
        adcs.append(adc)
    return packets, adcs


def run(r: Reassembler, datagrams: list[bytes], flush: bool = True) -> list[Result]:
    out: list[Result] = []
    for i, d in enumerate(datagrams):
        out += r.push(d, now_ns=10_000 + i)
    return out + (r.flush() if flush else [])


def test_clean_stream_delivers_every_frame_in_order() -> None:
    packets, adcs = make_stream(5)
    r = Reassembler(MINI, RX)
    out = run(r, [d for pk in packets for d in pk])
    assert all(isinstance(o, AssembledFrame) for o in out)
    frames = [o for o in out if isinstance(o, AssembledFrame)]
    assert [f.frame_counter for f in frames] == list(range(5))
    for f, adc in zip(frames, adcs, strict=True):
        assert bytes(f.adc_bytes) == adc and f.rx == RX
        assert f.iq(MINI).shape == (MINI.n_chirp, MINI.n_sample, 3, 2)
        assert f.first_ns < f.complete_ns and f.n_packets == len(packets[0])
    assert r.packets["received"] == sum(map(len, packets)) and r.open_frames == 0


@pytest.mark.parametrize("seed", range(40))
def test_every_frame_accounted_under_random_faults(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 12
    wrong = {int(c): (0, 3) for c in rng.choice(np.arange(1, n - 1), size=2, replace=False)}
    packets, adcs = make_stream(n, wrong, seed=seed)
    faults = StreamFaults(
        drop=float(rng.uniform(0, 0.03)),
        duplicate=float(rng.uniform(0, 0.1)),
        reorder=float(rng.uniform(0, 0.2)),
        reorder_depth=int(rng.integers(1, 40)),
    )
    tagged = [(c, k, d) for c, pk in enumerate(packets[1:-1], start=1) for k, d in enumerate(pk)]
    wire = [(0, k, d) for k, d in enumerate(packets[0])]
    wire += inject_faults(tagged, faults, rng)
    wire += [(n - 1, k, d) for k, d in enumerate(packets[-1])]
    arrived: dict[int, set[int]] = {}
    for c, k, _ in wire:
        arrived.setdefault(c, set()).add(k)

    out = run(Reassembler(MINI, RX), [d for _, _, d in wire])

    outcome: dict[int, str] = {}
    for o in out:
        c = o.frame_counter
        assert c is not None and c not in outcome, f"frame {c} accounted twice"
        if isinstance(o, FrameDrop):
            assert o.count == 1
            outcome[c] = str(o.reason)
        else:
            assert bytes(o.adc_bytes) == adcs[c]
            outcome[c] = "delivered"
    for c in range(n):
        got = arrived.get(c, set())
        if 0 not in got:
            want = "missing"
        elif c in wrong:
            want = "wrong_rx"
        elif len(got) == len(packets[c]):
            want = "delivered"
        else:
            want = "incomplete"
        assert outcome.get(c) == want, f"frame {c}: {outcome.get(c)} != {want} ({faults})"


def test_wrong_rx_and_length_mismatch_and_profile() -> None:
    packets, _ = make_stream(3, {1: (0, 3)})
    out = run(Reassembler(MINI, RX), [d for pk in packets for d in pk])
    drops = [o for o in out if isinstance(o, FrameDrop)]
    assert [(d.reason, d.frame_counter) for d in drops] == [(DropReason.WRONG_RX, 1)]
    assert "configured mask" in drops[0].detail

    # A header that claims 3 Rx but carries the bytes of 2: caught by length.
    adc = bytes(frame_nbytes(MINI, 2))
    h = FrameHeader(0, indices_to_mask(RX), ALL_TX, len(adc), MINI.profile_id, 0)
    out = run(Reassembler(MINI, RX), packetize(frame_record(h, adc), 0, 0))
    assert [(o.reason, o.frame_counter) for o in out if isinstance(o, FrameDrop)] == [
        (DropReason.WRONG_RX, 0)
    ]
    h = FrameHeader(0, indices_to_mask(RX), ALL_TX, frame_nbytes(MINI, 3), 1, 0)
    out = run(Reassembler(MINI, RX), packetize(frame_record(h, bytes(h.adc_nbytes)), 0, 0))
    assert [o.reason for o in out if isinstance(o, FrameDrop)] == [DropReason.WRONG_PROFILE]


def test_not_configured_then_configured() -> None:
    packets, _ = make_stream(4)
    r = Reassembler(MINI, None)
    out = run(r, [d for pk in packets[:2] for d in pk], flush=False)
    assert [o.reason for o in out if isinstance(o, FrameDrop)] == [DropReason.NOT_CONFIGURED] * 2
    r.set_expected(RX)
    out = run(r, [d for pk in packets[2:] for d in pk])
    assert [o.frame_counter for o in out if isinstance(o, AssembledFrame)] == [2, 3]


def test_idle_incomplete_frame_expires_after_timeout() -> None:
    packets, _ = make_stream(2)
    r = Reassembler(MINI, RX, timeout_s=0.5)
    out = run(r, packets[0] + packets[1][:-1], flush=False)
    assert len(out) == 1 and r.open_frames == 1
    assert r.expire(10_000 + 10**8) == []
    (drop,) = r.expire(10_000 + 10**9)
    assert isinstance(drop, FrameDrop) and drop.reason == DropReason.INCOMPLETE
    assert drop.frame_counter == 1 and r.open_frames == 0


def test_sender_restart_resynchronises() -> None:
    first, _ = make_stream(6, seed=1)
    again, adcs = make_stream(3, seed=2)  # a new sender: byte count and counter from 0
    r = Reassembler(MINI, RX)
    out = run(r, [d for pk in first for d in pk] + [d for pk in again for d in pk])
    frames = [o for o in out if isinstance(o, AssembledFrame)]
    assert [f.frame_counter for f in frames] == [0, 1, 2, 3, 4, 5, 0, 1, 2]
    assert bytes(frames[-1].adc_bytes) == adcs[-1]


def test_large_counter_gap_is_one_bulk_drop_and_junk_is_counted() -> None:
    packets, _ = make_stream(200)
    r = Reassembler(MINI, RX)
    out = run(r, packets[0] + packets[199] + [b"short", b"\0" * 2000])
    missing = [o for o in out if isinstance(o, FrameDrop)]
    assert [(m.reason, m.count) for m in missing] == [(DropReason.MISSING, 198)]
    assert r.packets["malformed"] == 2


def _datagram(seq: int, offset: int, payload: bytes) -> bytes:
    return PACKET_HEADER.pack(seq, offset & 0xFFFFFFFF, offset >> 32) + payload


def test_stray_far_ahead_datagram_destroys_no_good_frame() -> None:
    """Garbage that parses, with a byte offset far ahead, is only an orphan that never
    claims a place: the frames around it are delivered, nothing resynchronises."""
    packets, adcs = make_stream(6)
    stray = _datagram(7, 10**9, bytes(range(256)) * 4)
    wire = [d for pk in packets for d in pk]
    for at in (len(packets[0]) + 1, 3 * len(packets[0]) + 2):  # inside frames 1 and 3
        wire.insert(at, stray)
    stats = LinkStats()
    r = Reassembler(MINI, RX, stats=stats)
    out = run(r, wire, flush=False)
    assert [o.frame_counter for o in out if isinstance(o, AssembledFrame)] == list(range(6))
    assert all(isinstance(o, AssembledFrame) for o in out), out
    assert [bytes(o.adc_bytes) for o in out if isinstance(o, AssembledFrame)] == adcs
    assert not stats.events  # no "stream resynchronised"
    r.flush()
    assert r.packets["orphan_dropped"] == 1  # the stray (twice the same offset: one orphan)


def test_flipped_payload_bit_is_dropped_as_corrupt() -> None:
    packets, adcs = make_stream(3)
    bad = bytearray(packets[1][2])
    bad[100] ^= 0x10  # a sample bit, not the header
    packets[1][2] = bytes(bad)
    out = run(Reassembler(MINI, RX), [d for pk in packets for d in pk])
    assert [o.frame_counter for o in out if isinstance(o, AssembledFrame)] == [0, 2]
    (drop,) = [o for o in out if isinstance(o, FrameDrop)]
    assert drop.reason == DropReason.CORRUPT and drop.frame_counter == 1
    assert "CRC" in drop.detail


def test_datagram_at_a_shifted_byte_count_is_dropped_as_corrupt() -> None:
    """Slot 3's payload labelled as slot 4 (whose own datagram was lost): every byte count
    is filled, the bytes are wrong; the payload CRC catches it."""
    packets, _ = make_stream(3)
    pk = packets[1]
    seq, off, payload = parse_packet(pk[3])
    pk[4] = _datagram(seq + 1, off + MAX_PAYLOAD, bytes(payload))
    out = run(Reassembler(MINI, RX), [d for p in packets for d in p])
    assert [o.frame_counter for o in out if isinstance(o, AssembledFrame)] == [0, 2]
    assert [(o.reason, o.frame_counter) for o in out if isinstance(o, FrameDrop)] == [
        (DropReason.CORRUPT, 1)
    ]


def test_a_flood_of_header_copies_is_bounded_and_spares_the_frame() -> None:
    """Twenty copies of a header at other byte counts: at most 8 candidates are kept, the
    copies go first, and the frame itself is still delivered once."""
    packets, adcs = make_stream(2)
    _, _, head = parse_packet(packets[1][0])
    r = Reassembler(MINI, RX)
    out = run(r, packets[0] + packets[1][:1], flush=False)
    for k in range(20):
        out += r.push(_datagram(900 + k, 10**7 + k * 10**6, bytes(head)), now_ns=50_000 + k)
        assert r.open_frames <= 8
    for i, d in enumerate(packets[1][1:]):
        out += r.push(d, now_ns=60_000 + i)
    out += r.flush()
    assert [o.frame_counter for o in out if isinstance(o, AssembledFrame)] == [0, 1]
    assert [bytes(o.adc_bytes) for o in out if isinstance(o, AssembledFrame)] == adcs
    assert not [o for o in out if isinstance(o, FrameDrop)]  # the copies vanish unreported
