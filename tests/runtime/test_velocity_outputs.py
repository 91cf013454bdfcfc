"""Velocity in the runtime's outputs: the DBC's object velocity signals (known bits, their
resolution), boxes over a virtual bus into a CAN log decoded back with the DBC by
``deeperradar-can-decode``, the JSON lines and the MCAP scene, and the manifest's layout."""

from __future__ import annotations

import json
import time
import uuid
from dataclasses import replace
from pathlib import Path

import cantools
import numpy as np
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig.can_objects import (
    VELOCITY_RESOLUTION_MPS,
    decode_objects,
    decode_objects_with_velocity,
    encode_objects,
)
from deeperradar.hwconfig.errors import CanError, ExportError
from deeperradar.hwconfig.udp_packets import FrameHeader
from deeperradar.runtime.can_bus import TrafficLog, open_bus
from deeperradar.runtime.cli_can_decode import main as can_decode
from deeperradar.runtime.manifest import BOX_COLUMNS, VELOCITY_BOX_COLUMNS, Manifest, TensorSpec
from deeperradar.runtime.reassembly import AssembledFrame
from deeperradar.runtime.sinks import BoxesJsonl, CanObjectSink, Detections, read_boxes

DBC = Path(cc.__file__).with_name("radar.dbc")
BOXES = np.array(
    [
        [0.92, 23.1, -1.8, 0.8, 1.9, 4.5, 1.6, 0.02, 12.34, -3.21],
        [0.61, 48.0, 6.2, 0.7, 1.8, 4.2, 1.5, -3.0, -7.777, 0.012],
        [0.55, 70.0, 0.0, 0.9, 2.0, 4.6, 1.7, 1.0, 0.0, 0.0],
    ],
    dtype=np.float32,
)
FRAME = AssembledFrame(FrameHeader(7, 0b111, 0xFFF, 0, 2, 123_000_000), bytearray(32), 0, 0, 0, 1)


def det(counter: int, boxes: np.ndarray = BOXES) -> Detections:
    return Detections(counter, 1_765_731_000_123_456_789, time.time_ns(), boxes, 0.01)


def test_the_velocity_page_has_the_dbcs_bits() -> None:
    """OBJ_VX, OBJ_VY: 12-bit two's complement from bits 24 and 36, 0.05 m/s per count."""
    frames = encode_objects(
        3, BOXES[:1, 1:8], BOXES[:1, 0], cc.RollingCounter(), 0.0, [[-0.05, 1.0]]
    )
    assert len(frames) == 1 + 3
    header = cc.decode(*frames[0])
    assert header.int("OBJH_VELOCITY") == 1
    data = int.from_bytes(frames[3][1], "little")
    assert (data >> 12) & 0xF == 2  # OBJ_PAGE 2
    assert (data >> 24) & 0xFFF == 0xFFF  # -1 count = -0.05 m/s
    assert (data >> 36) & 0xFFF == 20  # 20 counts = 1.0 m/s
    # cantools reads the same values from the DBC file itself
    db = cantools.database.load_file(str(DBC))
    page = db.decode_message(frames[3][0], frames[3][1])
    assert page["OBJ_VX"] == pytest.approx(-0.05) and page["OBJ_VY"] == pytest.approx(1.0)


def test_objects_round_trip_with_velocity_within_the_resolution() -> None:
    frames = encode_objects(9, BOXES[:, 1:8], BOXES[:, 0], cc.RollingCounter(), 0.0, BOXES[:, 8:])
    frame_no, boxes, scores, velocity = decode_objects_with_velocity(frames)
    assert frame_no == 9 and velocity is not None
    # rounding to the nearest count: half a count, plus float32 input rounding
    np.testing.assert_allclose(velocity, BOXES[:, 8:], atol=VELOCITY_RESOLUTION_MPS / 2 + 1e-6)
    assert decode_objects(frames)[0] == 9  # the 3-tuple reader reads it too
    # without velocity: two pages a box, no velocity, as before
    plain = encode_objects(9, BOXES[:, 1:8], BOXES[:, 0], cc.RollingCounter())
    assert len(plain) == 1 + 2 * len(BOXES)
    assert decode_objects_with_velocity(plain)[3] is None
    with pytest.raises(CanError, match="all three pages"):
        decode_objects_with_velocity(frames[:-1])
    with pytest.raises(CanError, match="unexpected"):  # a velocity page the header denies
        decode_objects_with_velocity([plain[0], *frames[1:4]])
    with pytest.raises(CanError, match="cannot encode"):  # beyond +-102.4 m/s
        encode_objects(0, BOXES[:1, 1:8], BOXES[:1, 0], cc.RollingCounter(), 0.0, [[150.0, 0]])


def test_the_can_log_decodes_to_the_boxes_velocities(tmp_path: Path) -> None:
    channel = uuid.uuid4().hex
    bus, log_path = open_bus("virtual", channel), tmp_path / "objects.asc"
    log = TrafficLog(log_path)
    try:
        sink = CanObjectSink(bus, min_score=0.5, traffic_log=log)
        sink.write(FRAME, det(7))
    finally:
        log.close()
        bus.shutdown()
    out = tmp_path / "can.jsonl"
    assert can_decode([str(log_path), "--json", "--name", "RADAR_OBJECT", "--out", str(out)]) == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    pages = [r["signals"] for r in records if r["signals"]["OBJ_PAGE"] == 2]
    assert [p["OBJ_INDEX"] for p in pages] == [0, 1, 2]
    got = np.array([[p["OBJ_VX"], p["OBJ_VY"]] for p in pages])
    np.testing.assert_allclose(got, BOXES[:, 8:], atol=VELOCITY_RESOLUTION_MPS / 2 + 1e-6)


def test_a_velocity_beyond_the_dbc_is_left_out_of_can_only(tmp_path: Path) -> None:
    fast = BOXES.copy()
    fast[1, 8] = 300.0
    bus = open_bus("virtual", uuid.uuid4().hex)
    try:
        sink = CanObjectSink(bus)
        frames = sink.encode(det(1, fast))
    finally:
        bus.shutdown()
    assert sink.unsendable == 1
    velocity = decode_objects_with_velocity(frames)[3]
    assert velocity is not None
    np.testing.assert_allclose(velocity, fast[[0, 2], 8:], atol=VELOCITY_RESOLUTION_MPS / 2 + 1e-6)


def test_json_lines_carry_the_velocity_columns(tmp_path: Path) -> None:
    sink = BoxesJsonl(tmp_path / "boxes.jsonl")
    sink.write(FRAME, det(7))
    sink.close()
    (line,) = read_boxes(tmp_path / "boxes.jsonl")
    assert line["boxes"] == [[round(float(v), 5) for v in row] for row in BOXES]


def test_the_manifest_names_the_box_layout() -> None:
    base = _manifest()
    assert not base.has_velocity and base.outputs[0].columns == BOX_COLUMNS
    spec = TensorSpec("boxes", (16, 10), "float32", VELOCITY_BOX_COLUMNS)
    with_v = replace(base, outputs=(spec,))
    back = Manifest.from_json(with_v.to_json())
    assert back.has_velocity and back == with_v
    for bad in (
        TensorSpec("boxes", (16, 10), "float32", BOX_COLUMNS),
        TensorSpec("boxes", (16, 8), "float32", VELOCITY_BOX_COLUMNS),
    ):
        with pytest.raises(ExportError, match="columns"):
            replace(base, outputs=(bad,))


def _manifest() -> Manifest:
    from test_manifest import make  # the runtime tests' valid manifest

    return make()
