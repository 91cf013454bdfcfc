"""``Reassembler.push_batch`` is ``push`` of each datagram in turn: same frames, drops, counts.

The batch path parses a whole batch of datagrams with numpy and places a frame's payloads
with one copy; every accounting rule must stay that of the one-by-one path. Both paths get
the same wire (clean, lossy, duplicated, reordered, junk-laden by the fuzz test's
generators, restarted) cut into batches of random sizes, the same clock per batch, and must
produce identical results (every field, the record bytes included), identical datagram
counts and identical events.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_reassembly_fuzz import RX as FUZZ_RX
from test_reassembly_fuzz import Spec, build_junk, good_stream, scenario

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes
from deeperradar.hwconfig.emu.adc_stream import StreamFaults, inject_faults
from deeperradar.hwconfig.udp_packets import (
    MAX_DATAGRAM,
    FrameHeader,
    frame_record,
    indices_to_mask,
    packetize,
)
from deeperradar.runtime.datagram_batch import DatagramBatch, parse
from deeperradar.runtime.reassembly import AssembledFrame, Reassembler, Result
from deeperradar.runtime.stats import LinkStats

MINI = load_profile("mini")
RADIAL = load_profile("radial")


def _key(r: Result) -> tuple[object, ...]:
    if isinstance(r, AssembledFrame):
        return ("frame", r.header, bytes(r.record), r.byte_offset, r.first_ns, r.complete_ns,
                r.n_packets)  # fmt: skip
    return ("drop", r.reason, r.frame_counter, r.detail, r.count)


def both_paths(
    make: object, wire: list[bytes], cuts: list[int], flush: bool = True
) -> tuple[list[Result], list[Result]]:
    """The wire through ``push`` one by one and through ``push_batch`` in batches ending at
    ``cuts``; asserts identical results, counts and events; returns both result lists."""
    assert callable(make)
    one_stats, batch_stats = LinkStats(), LinkStats()
    one: Reassembler = make(one_stats)
    many: Reassembler = make(batch_stats)
    a: list[Result] = []
    b: list[Result] = []
    start = 0
    for k, end in enumerate([*cuts, len(wire)]):
        if end <= start:
            continue
        now = 1_000 + 10 * k
        batch = DatagramBatch(end - start)
        for d in wire[start:end]:
            a += one.push(d, now)
            batch.append(d)
        b += many.push_batch(batch.slots, batch.lengths[: batch.n], now)
        start = end
    if flush:
        a += one.flush()
        b += many.flush()
    assert [_key(r) for r in b] == [_key(r) for r in a]
    assert many.packets == one.packets
    assert batch_stats.as_dict()["packets"] == one_stats.as_dict()["packets"]
    assert batch_stats.events == one_stats.events
    return a, b


def _cuts(n: int, seed: int, most: int = 64) -> list[int]:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.integers(1, most + 1, size=n)).tolist()


def _stream(profile_rx: tuple[int, ...], n: int, seed: int, profile: object = MINI) -> list[bytes]:
    from deeperradar.hwconfig.profile import Profile

    assert isinstance(profile, Profile)
    rng = np.random.default_rng(seed)
    seq = byte = 0
    wire: list[bytes] = []
    for c in range(n):
        adc = rng.integers(0, 256, frame_nbytes(profile, len(profile_rx)), dtype=np.uint8)
        all_tx = indices_to_mask(list(range(profile.n_tx)))
        h = FrameHeader(c, indices_to_mask(profile_rx), all_tx, adc.size, profile.profile_id, c)
        rec = frame_record(h, adc.tobytes())
        pk = packetize(rec, seq, byte)
        seq, byte = seq + len(pk), byte + len(rec)
        wire += pk
    return wire


@pytest.mark.parametrize(
    "faults",
    [
        StreamFaults(),
        StreamFaults(drop=0.01, seed=1),
        StreamFaults(duplicate=0.05, seed=2),
        StreamFaults(reorder=0.1, reorder_depth=40, seed=3),
        StreamFaults(drop=0.005, duplicate=0.03, reorder=0.05, seed=4),
    ],
    ids=["clean", "drop", "duplicate", "reorder", "mixed"],
)
def test_batch_path_accounts_as_the_one_by_one_path(faults: StreamFaults) -> None:
    rx = (0, 3, 9)
    wire = _stream(rx, 6, seed=7)
    wire = inject_faults(wire, faults, np.random.default_rng(faults.seed))
    a, _ = both_paths(lambda s: Reassembler(MINI, rx, stats=s), wire, _cuts(len(wire), 5))
    if faults == StreamFaults():
        assert sum(isinstance(r, AssembledFrame) for r in a) == 6


def test_batch_path_on_a_radial_frame_with_a_wrong_rx_frame_and_a_restart() -> None:
    rx = tuple(range(16))
    wire = _stream(rx, 2, seed=1, profile=RADIAL)
    wrong = _stream((0, 1), 1, seed=2, profile=RADIAL)  # another Rx set, then byte count 0 again
    wire = wire + wrong
    a, _ = both_paths(lambda s: Reassembler(RADIAL, rx, stats=s), wire, _cuts(len(wire), 3, 512))
    assert [type(r).__name__ for r in a][:2] == ["AssembledFrame", "AssembledFrame"]


def test_batch_path_counts_malformed_and_oversized_datagrams() -> None:
    wire = _stream((0, 3, 9), 2, seed=4)
    wire.insert(5, b"\x00" * 10)  # no payload
    wire.insert(9, wire[8] + b"\x00" * (MAX_DATAGRAM + 5 - len(wire[8])))  # oversized
    wire.insert(12, wire[11][:200])  # cut short: off the frame's grid by length
    a, _ = both_paths(lambda s: Reassembler(MINI, (0, 3, 9), stats=s), wire, [4, 10, 30])
    assert sum(isinstance(r, AssembledFrame) for r in a) == 2


def test_parse_reads_the_48_bit_byte_count() -> None:
    batch = DatagramBatch(2)
    for d in packetize(b"x" * 3000, 7, (1 << 40) + 5)[:2]:
        batch.append(d)
    offsets, special = parse(batch.slots, batch.lengths[: batch.n])
    assert offsets.tolist() == [(1 << 40) + 5, (1 << 40) + 5 + 1456]
    assert special.tolist() == [False, False]


EXAMPLES = int(os.environ.get("DEEPERRADAR_FUZZ_EXAMPLES", "100"))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario(), st.integers(0, 2**16), st.integers(1, 40))
def test_batch_path_matches_under_arbitrary_junk(
    case: tuple[int, int, int, list[Spec]], cut_seed: int, most: int
) -> None:
    n_frames, seed, first_byte, specs = case
    stream = good_stream(n_frames, seed, first_byte)
    wire = [d for pk in stream.datagrams for d in pk]
    placed = sorted(
        (
            (max(pos, e), d)
            for pos, kind, a, b, c in specs
            for d, e in [build_junk(stream, kind, a, b, c)]
        ),
        key=lambda t: t[0],
        reverse=True,
    )
    for pos, d in placed:
        wire.insert(pos, d)
    both_paths(
        lambda s: Reassembler(MINI, FUZZ_RX, stats=s), wire, _cuts(len(wire), cut_seed, most)
    )
