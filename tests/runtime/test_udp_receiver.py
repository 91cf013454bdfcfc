"""Streamer -> loopback UDP -> receiver: faults on the wire, every frame accounted for."""

from __future__ import annotations

import time

import pytest

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.emu.adc_stream import AdcStreamer, SimulatedSource, StreamFaults
from deeperradar.runtime import udp_receiver
from deeperradar.runtime.frame_queue import FrameQueue
from deeperradar.runtime.reassembly import AssembledFrame, Reassembler
from deeperradar.runtime.stats import DropReason, LinkStats
from deeperradar.runtime.udp_receiver import UdpReceiver, kernel_rmem_max

MINI = load_profile("mini")
RX = (1, 4, 6)


@pytest.mark.parametrize("recvmmsg", [True, False], ids=["recvmmsg", "recv_into"])
def test_loopback_stream_with_faults_is_fully_accounted(
    recvmmsg: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if recvmmsg and not udp_receiver.HAVE_RECVMMSG:
        pytest.skip("no recvmmsg in this C library")
    monkeypatch.setattr(udp_receiver, "HAVE_RECVMMSG", recvmmsg)
    stats = LinkStats()
    queue: FrameQueue[AssembledFrame] = FrameQueue(64)
    rx = UdpReceiver(Reassembler(MINI, RX, stats=stats), queue, stats, port=0)
    faults = StreamFaults(drop=0.003, duplicate=0.02, reorder=0.05, wrong_rx_frames={2}, seed=4)
    src = SimulatedSource(MINI, seed=0)
    with rx, AdcStreamer(MINI, src, rx.address, rx=RX, faults=faults) as st:
        assert rx.rcvbuf_effective > 0
        rx.start()
        st.start()
        time.sleep(0.75)
        st.stop()
        time.sleep(0.1)
        rx.stop()
        sent = st.frame_counter
    frames = queue.drain()
    for f in frames:
        stats.record_delivered(f.transport_latency_s)
        assert f.rx == RX and bytes(f.adc_bytes) == src.frame(f.frame_counter, RX, tuple(range(12)))
    d = stats.as_dict()
    assert d["drops"][DropReason.WRONG_RX] == 1
    assert sent - 1 <= stats.accounted <= sent, d  # a lost first header hides one frame at most
    assert d["packets"]["duplicate"] > 0 and len(frames) >= sent - 4
    assert d["radar_to_dequeue_p99_ms"] is not None and d["radar_to_dequeue_p99_ms"] < 200


def test_rmem_max_is_readable_here() -> None:
    cap = kernel_rmem_max()
    assert cap is None or cap > 0
