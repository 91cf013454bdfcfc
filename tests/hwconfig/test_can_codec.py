"""The radar DBC and its codecs: known answers, round trips of every message, rejections."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import numpy as np
import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import can_objects as co
from deeperradar.hwconfig import load_profile
from deeperradar.hwconfig.channels import ChannelConfig
from deeperradar.hwconfig.errors import CanError

# One valid value set per message (or per page of a multiplexed message).
SAMPLES: list[tuple[str, dict[str, float]]] = [
    ("RADAR_CMD", {"CMD": cc.Command.APPLY, "HOST_NONCE": 0}),
    ("RADAR_CMD", {"CMD": cc.Command.SYNC, "HOST_NONCE": 0xFE_DCBA_9876}),
    ("RADAR_CFG_CHANNELS", {"PROFILE_ID": 2, "RX_EN_MASK": 0x1089, "TX_EN_MASK": 0xFFF}),
    ("RADAR_CFG_PROFILE", {"PRF_PAGE": 0, "N_SAMPLE": 512, "N_CHIRP": 256, "FRAME_PERIOD": 200.0}),
    ("RADAR_CFG_PROFILE", {"PRF_PAGE": 1, "START_FREQ": 76_627_442_000, "RAMP_SLOPE": 23.284}),
    ("RADAR_CFG_PROFILE", {"PRF_PAGE": 2, "SAMPLE_RATE": 16_000, "CHIRP_PERIOD": 64.0}),
    (
        "RADAR_CFG_ACK",
        {"CFG_COUNTER_ECHO": 9, "ACKED_MSG": 2, "RESULT": 1, "REASON": cc.AckReason.REFUSED},
    ),
    (
        "RADAR_STATUS",
        {
            "STATE": cc.RadarState.RUNNING,
            "RX_ACTIVE_MASK": 0xA5A5,
            "TX_ACTIVE_MASK": 0x0F0,
            "CFG_COUNTER_ECHO": 14,
            "FRAME_COUNTER": 201,
            "ERROR_CODE": cc.ErrorCode.REBOOTED,
        },
    ),
    ("RADAR_AUTH", {"FV_LSB": 0xABC, "MAC": 0xFE_DCBA_9876}),
    ("RADAR_SESSION", {"PROFILE_ID": 2, "RADAR_NONCE": 0x12_3456_789A}),
    ("RADAR_RAUTH", {"SEQ_LSB": 0x123, "MAC": 0xFE_DCBA_9876}),
    ("RADAR_FRESHNESS", {"FRESHNESS": 0xFFFF_FFFF_FFFE}),
    (
        "RADAR_OBJECT_HEADER",
        {"OBJH_VELOCITY": 1, "N_OBJECTS": 3, "FRAME_ID": 123_456_789, "LATENCY": 17},
    ),
    ("RADAR_OBJECT", {"OBJ_PAGE": 0, "OBJ_INDEX": 2, "OBJ_X": 97.36, "OBJ_Y": -12.5, "OBJ_Z": 0.8}),
    (
        "RADAR_OBJECT",
        {
            "OBJ_PAGE": 1,
            "OBJ_INDEX": 2,
            "OBJ_W": 1.85,
            "OBJ_L": 4.6,
            "OBJ_H": 1.5,
            "OBJ_YAW": -1.5625,
            "OBJ_SCORE": 0.87,
        },
    ),
    ("RADAR_OBJECT", {"OBJ_PAGE": 2, "OBJ_INDEX": 2, "OBJ_VX": -102.4, "OBJ_VY": 102.35}),
]


def test_crc8_sae_j1850_check_value() -> None:
    # Published check value of CRC-8/SAE-J1850 (reveng catalogue): "123456789" -> 0x4B.
    assert cc.crc8_sae_j1850(b"123456789") == 0x4B
    assert cc.crc8_sae_j1850(b"") == 0x00  # init 0xFF xor-out 0xFF


def test_dbc_loads_with_cantools_and_ships() -> None:
    db = cantools.database.load_file(str(cc.DBC_PATH))
    names = {m.name for m in db.messages}
    assert {
        "RADAR_CFG_CHANNELS",
        "RADAR_CFG_PROFILE",
        "RADAR_CMD",
        "RADAR_CFG_ACK",
        "RADAR_STATUS",
        "RADAR_OBJECT_HEADER",
        "RADAR_OBJECT",
    } <= names
    assert all(m.frame_id <= 0x7FF and not m.is_extended_frame for m in db.messages)
    assert db.get_message_by_name("RADAR_STATUS").cycle_time == 100
    assert Path(cc.DBC_PATH).parent.name == "hwconfig"
    # pyproject ships *.dbc as package data of deeperradar.hwconfig.
    pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
    if pyproject.is_file():
        assert '"*.dbc"' in pyproject.read_text()


def test_channel_frame_known_bytes() -> None:
    arb, data = cc.encode(
        "RADAR_CFG_CHANNELS", {"PROFILE_ID": 2, "RX_EN_MASK": 0x1089, "TX_EN_MASK": 0xABC}, 5
    )
    assert arb == 0x101
    # byte1: counter 5; byte2: profile 2; bytes 3-4: Rx mask LE; bytes 5-6: Tx mask (12 bit) LE.
    assert data[1:] == bytes([0x05, 0x02, 0x89, 0x10, 0xBC, 0x0A, 0x00])
    assert data[0] == cc.crc8_sae_j1850(bytes([0x01, 0x01]) + data[1:])


@pytest.mark.parametrize(
    ("name", "values"), SAMPLES, ids=[f"{n}-{i}" for i, (n, _) in enumerate(SAMPLES)]
)
def test_round_trip_every_message(name: str, values: dict[str, float]) -> None:
    for counter in (0, 7, 15):
        arb, data = cc.encode(name, values, counter)
        frame = cc.decode(arb, data)
        assert frame.name == name and frame.counter == counter
        assert frame.signals.keys() == values.keys()
        for key, want in values.items():
            assert math.isclose(frame[key], want, abs_tol=1e-9), (key, frame[key], want)


@pytest.mark.parametrize("profile_name", ["mini", "radial"])
def test_profile_pages_round_trip(profile_name: str) -> None:
    profile = load_profile(profile_name)
    pages = cc.profile_pages(profile)
    assert [p["PRF_PAGE"] for p in pages] == [0, 1, 2]
    for page in pages:
        back = cc.quantized("RADAR_CFG_PROFILE", page)
        msg = cc.message("RADAR_CFG_PROFILE")
        for key, value in page.items():
            scale = msg.get_signal_by_name(key).scale
            assert abs(back[key] - value) <= scale / 2 + 1e-9, key
    # The two shipped profiles must be distinguishable on the wire.
    other = cc.profile_pages(load_profile("radial" if profile_name == "mini" else "mini"))
    assert not all(
        cc.same_values(cc.quantized("RADAR_CFG_PROFILE", a), cc.quantized("RADAR_CFG_PROFILE", b))
        for a, b in zip(pages, other, strict=True)
    )


def test_channel_config_to_frame() -> None:
    cfg = ChannelConfig.for_profile(load_profile("mini"), [1, 4, 6, 13])
    arb, data = cc.encode(
        "RADAR_CFG_CHANNELS",
        {"PROFILE_ID": cfg.profile_id, "RX_EN_MASK": cfg.rx_mask, "TX_EN_MASK": cfg.tx_mask},
        0,
    )
    assert cc.decode(arb, data).int("RX_EN_MASK") == (1 << 1) | (1 << 4) | (1 << 6) | (1 << 13)


def test_rejects_unknown_id_wrong_dlc_bad_crc() -> None:
    arb, data = cc.encode("RADAR_CMD", {"CMD": cc.Command.START}, 1)
    with pytest.raises(cc.CanFrameError) as err:
        cc.decode(0x7AB, data)
    assert err.value.reason is cc.FrameReason.UNKNOWN_ID
    with pytest.raises(cc.CanFrameError) as err:
        cc.decode(arb, data + b"\x00")
    assert err.value.reason is cc.FrameReason.BAD_DLC and "DLC 9, expected 8" in str(err.value)
    corrupt = bytes([data[0], data[1], data[2] ^ 0x01, *data[3:]])
    with pytest.raises(cc.CanFrameError) as err:
        cc.decode(arb, corrupt)
    assert err.value.reason is cc.FrameReason.BAD_CRC
    # The same payload under another id of the same length fails its CRC: the id is covered.
    ack_like = cc.encode("RADAR_SESSION", {"PROFILE_ID": 1, "RADAR_NONCE": 3}, 1)[1]
    with pytest.raises(cc.CanFrameError) as err:
        cc.decode(arb, ack_like)
    assert err.value.reason is cc.FrameReason.BAD_CRC
    assert isinstance(err.value, CanError)


def test_rejects_value_outside_val_table() -> None:
    # A CMD of 9 with a valid CRC: intact on the wire, meaningless to the radar.
    payload = bytearray([0, 0x02, 9, 0, 0, 0, 0, 0])
    payload[0] = cc.frame_crc(0x100, bytes(payload))
    with pytest.raises(cc.CanFrameError) as err:
        cc.decode(0x100, bytes(payload))
    assert err.value.reason is cc.FrameReason.BAD_VALUE


def test_encode_rejects_out_of_range_and_missing() -> None:
    with pytest.raises(CanError, match="cannot encode"):
        cc.encode(
            "RADAR_CFG_CHANNELS", {"PROFILE_ID": 2, "RX_EN_MASK": 1 << 16, "TX_EN_MASK": 1}, 0
        )
    with pytest.raises(CanError, match="cannot encode"):
        cc.encode("RADAR_CFG_CHANNELS", {"PROFILE_ID": 2}, 0)
    with pytest.raises(CanError, match="counter"):
        cc.encode("RADAR_CMD", {"CMD": 1}, 16)
    with pytest.raises(cc.CanFrameError, match="not in the radar database"):
        cc.encode("RADAR_NOPE", {}, 0)


def test_rolling_counter_wraps() -> None:
    counter = cc.RollingCounter(start=14)
    assert [counter.next() for _ in range(4)] == [14, 15, 0, 1]


def test_counter_tracker_accepts_wrap_and_gaps() -> None:
    tracker = cc.CounterTracker(max_delta=3)
    for c in (13, 14, 15, 0, 1):
        tracker.check("s", c)
    tracker.check("s", 4)  # two frames lost: still fresh
    assert tracker.lost == 2
    tracker.check("other", 9)  # streams are independent


def test_counter_tracker_rejects_repeated_and_stale() -> None:
    tracker = cc.CounterTracker(max_delta=3, resync_after=3)
    tracker.check(1, 5)
    with pytest.raises(cc.CanFrameError) as err:
        tracker.check(1, 5, arbitration_id=0x111)
    assert err.value.reason is cc.FrameReason.REPEATED_COUNTER and "0x111" in str(err.value)
    with pytest.raises(cc.CanFrameError) as err:
        tracker.check(1, 3)
    assert err.value.reason is cc.FrameReason.STALE_COUNTER
    with pytest.raises(cc.CanFrameError):
        tracker.check(1, 9)  # jump of 4 > max_delta
    tracker.check(1, 6)


def test_counter_tracker_resyncs_to_a_restarted_sender() -> None:
    tracker = cc.CounterTracker(max_delta=3, resync_after=2)
    tracker.check("radar", 10)
    with pytest.raises(cc.CanFrameError):
        tracker.check("radar", 0)  # the sender rebooted
    tracker.check("radar", 1)  # two in a row that follow each other: adopted
    tracker.check("radar", 2)
    with pytest.raises(cc.CanFrameError):
        tracker.check("radar", 2)
    tracker.reset("radar")
    tracker.check("radar", 2)


def test_frame_validator_counts_reasons() -> None:
    validator = cc.FrameValidator()
    arb, data = cc.encode("RADAR_CMD", {"CMD": 1}, 4)
    assert validator.validate(arb, data).counter == 4
    with pytest.raises(cc.CanFrameError):
        validator.validate(arb, data)
    with pytest.raises(cc.CanFrameError):
        validator.validate(arb, data[:3])
    assert validator.rejected == {cc.FrameReason.REPEATED_COUNTER: 1, cc.FrameReason.BAD_DLC: 1}


def test_objects_round_trip() -> None:
    boxes = np.array([[12.3, -4.5, 0.9, 1.9, 4.5, 1.6, 0.3], [88.0, 20.2, 1.1, 2.0, 5.1, 1.7, 3.5]])
    scores = np.array([0.91, 0.4])
    frames = co.encode_objects(42, boxes, scores, cc.RollingCounter(), latency_ms=12.4)
    assert len(frames) == 1 + 2 * 2
    frame_no, back, back_scores = co.decode_objects(frames)
    assert frame_no == 42
    want = boxes.copy()
    want[1, 6] = 3.5 - 2 * np.pi  # yaw wrapped into [-pi, pi)
    np.testing.assert_allclose(back[:, :3], want[:, :3], atol=0.011)
    np.testing.assert_allclose(back[:, 3:6], want[:, 3:6], atol=0.051)
    np.testing.assert_allclose(back[:, 6], want[:, 6], atol=0.0032)
    np.testing.assert_allclose(back_scores, scores, atol=0.006)
    with pytest.raises(CanError, match="incomplete"):
        co.decode_objects(frames[:-1])
    with pytest.raises(CanError, match="cannot encode"):
        co.encode_objects(0, [[300.0, 0, 0, 1, 1, 1, 0]], [0.5], cc.RollingCounter())


def test_enums_match_dbc_tables() -> None:
    choices = cc.message("RADAR_CFG_ACK").get_signal_by_name("REASON").choices
    assert choices is not None
    assert {int(k): str(v) for k, v in choices.items()} == {r.value: r.name for r in cc.AckReason}
