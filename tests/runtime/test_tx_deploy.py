"""A Tx subset on the vehicle path: frames of another Tx set refused, TX_EN_MASK pushed and
echoed, an (n_T, n_R) export run against the emulated radar (in-process, real buses)."""

from __future__ import annotations

import logging
import uuid
from pathlib import Path

import can_logs
import numpy as np
import pytest
from emulated_radar import emulated_radar
from export_fixture import expected_boxes, write_fixture_export

from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.adc import frame_nbytes, unpack_frame
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.emu.adc_sources import SimulatedSource, write_replay
from deeperradar.hwconfig.emu.adc_stream import StreamFaults
from deeperradar.hwconfig.emu.emulator import EmulatorFaults, NullStreamer, RadarEmulator
from deeperradar.hwconfig.errors import FrameError
from deeperradar.hwconfig.udp_packets import (
    FRAME_HEADER_NBYTES,
    FrameHeader,
    frame_record,
    indices_to_mask,
    packetize,
)
from deeperradar.runtime.bundle_trust import TrustPolicy
from deeperradar.runtime.can_bus import open_bus
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig
from deeperradar.runtime.radar_link import RadarLink, RadarMismatchError
from deeperradar.runtime.reassembly import AssembledFrame, FrameDrop, Reassembler
from deeperradar.runtime.runner import ModelProcessor, ModelRunner, open_export
from deeperradar.runtime.session import run
from deeperradar.runtime.sinks import read_boxes
from deeperradar.runtime.stats import DropReason

MINI = load_profile("mini")
UNSIGNED = TrustPolicy(allow_unsigned=True)  # fixture exports are not signed
RX = (0, 3, 7, 12)
TX = (3, 7, 11)  # Tx0 off: slots 7, 11, 15, a pattern that does not repeat
TX_MASK = (1 << 3) | (1 << 7) | (1 << 11)


def _record(counter: int, tx_mask: int) -> bytes:
    adc = bytes(frame_nbytes(MINI, len(RX)))
    h = FrameHeader(counter, indices_to_mask(RX), tx_mask, len(adc), MINI.profile_id, counter)
    return frame_record(h, adc)


def _push(r: Reassembler, records: list[bytes]) -> list[AssembledFrame | FrameDrop]:
    out: list[AssembledFrame | FrameDrop] = []
    seq = byte = 0
    for rec in records:
        for d in packetize(rec, seq, byte):
            out += r.push(d, now_ns=1000 + seq)
            seq += 1
        byte += len(rec)
    return out + r.flush()


def test_reassembler_refuses_frames_of_another_tx_set() -> None:
    records = [_record(0, TX_MASK), _record(1, 0xFFF), _record(2, TX_MASK), _record(3, 1 << 3)]
    out = _push(Reassembler(MINI, RX, tx=TX), records)
    delivered = [o.frame_counter for o in out if isinstance(o, AssembledFrame)]
    drops = [o for o in out if isinstance(o, FrameDrop)]
    assert delivered == [0, 2]
    assert [(d.reason, d.frame_counter) for d in drops] == [(DropReason.WRONG_TX, 1)] + [
        (DropReason.WRONG_TX, 3)
    ]
    assert "transmitted by Tx [0, 1, 2" in drops[0].detail and "configured Tx [3, 7, 11]" in (
        drops[0].detail
    )
    assert [o.tx for o in out if isinstance(o, AssembledFrame)] == [TX, TX]


def test_reassembler_expects_all_tx_by_default() -> None:
    out = _push(Reassembler(MINI, RX), [_record(0, 0xFFF), _record(1, TX_MASK)])
    assert [type(o).__name__ for o in out] == ["AssembledFrame", "FrameDrop"]
    assert isinstance(out[1], FrameDrop) and out[1].reason == DropReason.WRONG_TX


def test_the_model_refuses_a_frame_of_another_tx_set(tmp_path: Path) -> None:
    """The second line of defence, behind the receiver: the runner checks the Tx too."""
    write_fixture_export(tmp_path, MINI, RX, tx=TX)
    runner = ModelRunner(open_export(tmp_path, MINI, trust=UNSIGNED))
    adc = SimulatedSource(MINI, seed=1).frame(0, RX, TX)

    def frame(tx_mask: int) -> AssembledFrame:
        h = FrameHeader(0, indices_to_mask(RX), tx_mask, len(adc), MINI.profile_id, 1000)
        return AssembledFrame(h, bytearray(FRAME_HEADER_NBYTES) + bytearray(adc), 0, 0, 0, 1)

    assert runner.run(frame(TX_MASK)).shape == (6, 8)
    with pytest.raises(FrameError, match=r"transmitted by Tx \[3, 7\], the model was exported"):
        runner.run(frame((1 << 3) | (1 << 7)))
    processor = ModelProcessor(runner)
    assert processor(frame(0xFFF)) is None and processor.refused == {"wrong_tx": 1}


@pytest.mark.parametrize("fault", [None, 0xFFF], ids=["honest", "runs-all-tx"])
def test_the_link_pushes_tx_en_mask_and_checks_tx_active_mask(fault: int | None) -> None:
    channel = uuid.uuid4().hex
    radar_bus, host_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    streamer = NullStreamer()
    emu = RadarEmulator(
        radar_bus, MINI, streamer, heartbeat_s=0.02, faults=EmulatorFaults(apply_tx_mask=fault)
    )
    emu.start()
    try:
        link = RadarLink(host_bus, MINI, ChannelConfig.for_profile(MINI, RX, TX), 0.05, 2)
        if fault is None:
            link.configure()
            assert streamer.tx == TX and emu.tx_mask == TX_MASK
            assert link.status is not None and link.status.tx_mask == TX_MASK
        else:  # acknowledged, but the radar transmits with all 12: a mismatch, loudly
            with pytest.raises(RadarMismatchError, match="tx=0xFFF .* expected .* tx=0x888"):
                link.configure()
    finally:
        emu.stop()
        radar_bus.shutdown()
        host_bus.shutdown()


def _tx_masks(log: Path) -> tuple[list[int], list[int]]:
    """TX_EN_MASK the host pushed, TX_ACTIVE_MASK of every RUNNING RADAR_STATUS it received."""
    running = can_logs.reported_while_running(log, "TX_ACTIVE_MASK")
    return can_logs.pushed(log, "TX_EN_MASK"), running


def test_a_tx_subset_export_runs_against_the_emulated_radar(tmp_path: Path) -> None:
    """TX_EN_MASK pushed and echoed, every frame from only those Tx, the model fed them."""
    manifest = write_fixture_export(tmp_path / "export", MINI, RX, tx=TX)
    assert manifest.channels.tx_mask == TX_MASK and manifest.schema_version == 3
    log = tmp_path / "can.asc"
    report = run(
        RuntimeConfig(
            export=tmp_path / "export",
            allow_unsigned=True,
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            frames=5,
            boxes_out=tmp_path / "boxes.jsonl",
            can_log=log,
            emulate=EmulateConfig(seed=0),
        )
    )
    assert report.error is None, report.error
    assert report.stats.dropped == 0 and report.summary["model"]["frames_refused"] == {}
    assert report.summary["config"]["tx"] == list(TX) and report.summary["model"]["n_tx"] == 3
    sent, running = _tx_masks(log)
    assert sent == [TX_MASK] and running and set(running) == {TX_MASK}
    source = SimulatedSource(MINI, seed=0)  # the emulator's scene with only TX transmitting
    lines = read_boxes(tmp_path / "boxes.jsonl")
    assert len(lines) == report.stats.delivered >= 5
    for line in lines:
        iq = unpack_frame(source.frame(line["frame"], RX, TX), MINI, len(RX))
        want = expected_boxes(np.ascontiguousarray(iq.transpose(0, 2, 1, 3)))
        np.testing.assert_allclose(np.asarray(line["boxes"]).reshape(-1, 8), want, atol=2e-5)


def test_frames_of_another_tx_set_are_dropped_with_a_reason(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The radar sends two frames transmitted by another Tx set: dropped (wrong_tx), logged."""
    write_fixture_export(tmp_path / "export", MINI, RX, tx=TX)
    faults = StreamFaults(wrong_tx_frames=frozenset({2, 4}))
    with emulated_radar(faults=faults) as radar:
        with caplog.at_level(logging.WARNING, logger="deeperradar.runtime.udp_receiver"):
            report = run(
                RuntimeConfig(
                    export=tmp_path / "export",
                    allow_unsigned=True,
                    can_channel=radar.channel,
                    udp_port=radar.port,
                    frames=6,
                    boxes_out=tmp_path / "boxes.jsonl",
                )
            )
    assert report.error is None, report.error
    assert report.stats.drops[DropReason.WRONG_TX] == 2
    assert report.summary["drops"]["wrong_tx"] == 2
    frames = [line["frame"] for line in read_boxes(tmp_path / "boxes.jsonl")]
    assert 2 not in frames and 4 not in frames and len(frames) == report.stats.delivered
    warned = [r.getMessage() for r in caplog.records if "wrong_tx" in r.getMessage()]
    assert warned and "transmitted by Tx [3, 7]" in warned[0]


def test_a_replay_of_another_tx_set_delivers_nothing(tmp_path: Path) -> None:
    """Recorded with all 12 Tx, run for an export at 3: every frame refused, the run fails."""
    sim = SimulatedSource(MINI, seed=0)
    all_tx = tuple(range(MINI.n_tx))
    frames = [sim.frame(i, RX, all_tx) for i in range(3)]
    write_replay(tmp_path / "rec", MINI, frames, rx=RX)
    write_fixture_export(tmp_path / "export", MINI, RX, tx=TX)
    report = run(
        RuntimeConfig(
            export=tmp_path / "export",
            allow_unsigned=True,
            can_channel=uuid.uuid4().hex,
            udp_port=0,
            duration_s=1.0,
            emulate=EmulateConfig(replay=tmp_path / "rec"),
        )
    )
    assert report.error is not None and "no frame was delivered" in str(report.error)
    assert report.stats.delivered == 0 and report.stats.drops[DropReason.WRONG_TX] >= 3
