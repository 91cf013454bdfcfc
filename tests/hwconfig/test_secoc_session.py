"""The SecOC session (hwconfig.secoc_session): challenges, the radar's authenticators, the gate."""

from __future__ import annotations

from pathlib import Path

import pytest

from deeperradar.hwconfig import can_codec as cc
from deeperradar.hwconfig import secoc
from deeperradar.hwconfig import secoc_session as ss
from deeperradar.hwconfig.errors import ConfigError

KEY = secoc.SecOcKey(bytes(range(16)))
HOST_NONCE = 0x01_0203_0405
RADAR_NONCE = 0xAA_BBCC_DDEE


def _status(counter: int, state: int = cc.RadarState.RUNNING) -> tuple[int, bytes]:
    values = {
        "STATE": state,
        "RX_ACTIVE_MASK": 0x0249,
        "TX_ACTIVE_MASK": 0xFFF,
        "CFG_COUNTER_ECHO": 3,
        "FRAME_COUNTER": 7,
        "ERROR_CODE": 0,
    }
    return cc.encode("RADAR_STATUS", values, counter)


def _session_frame() -> tuple[int, bytes]:
    return cc.encode("RADAR_SESSION", {"PROFILE_ID": 2, "RADAR_NONCE": RADAR_NONCE}, 0)


def test_session_bytes_and_radar_mac_layout() -> None:
    session = ss.session_bytes(HOST_NONCE, RADAR_NONCE)
    assert session == bytes.fromhex("0102030405aabbccddee")
    signer = ss.RadarSigner(KEY, session)
    arb, payload = _status(4)
    rauth = cc.decode(*signer.authenticator(arb, payload))
    assert rauth.name == "RADAR_RAUTH" and rauth.int("SEQ_LSB") == 1
    data = arb.to_bytes(2, "big") + payload + (1).to_bytes(6, "big") + session
    assert rauth.int("MAC") == int.from_bytes(KEY.cmac(data)[:5], "big")
    # Another session, the same frame and sequence number: another MAC.
    other = ss.RadarSigner(KEY, ss.session_bytes(HOST_NONCE + 1, RADAR_NONCE))
    assert cc.decode(*other.authenticator(arb, payload)).int("MAC") != rauth.int("MAC")


def test_nonces_are_random_and_never_zero() -> None:
    nonces = {ss.new_nonce() for _ in range(64)}
    assert len(nonces) == 64 and 0 not in nonces and max(nonces) < 1 << ss.NONCE_BITS


def _gate_with_session() -> tuple[ss.RadarFrameGate, ss.RadarSigner]:
    gate = ss.RadarFrameGate(KEY)
    gate.begin(HOST_NONCE)
    signer = ss.RadarSigner(KEY, ss.session_bytes(HOST_NONCE, RADAR_NONCE))
    arb, payload = _session_frame()
    assert gate.offer(cc.decode(arb, payload), payload) is None
    frame, why = gate.authenticate(cc.decode(*signer.authenticator(arb, payload)))
    assert frame is not None and frame.name == "RADAR_SESSION" and why is None and gate.open
    return gate, signer


def test_gate_takes_authenticated_frames_and_drops_the_rest() -> None:
    gate, signer = _gate_with_session()
    arb, payload = _status(5)
    rauth = cc.decode(*signer.authenticator(arb, payload))
    gate.offer(cc.decode(arb, payload), payload)
    frame, _ = gate.authenticate(rauth)
    assert frame is not None and frame.name == "RADAR_STATUS"
    # The same pair again (a replay within the session): stale sequence number.
    gate.offer(cc.decode(arb, payload), payload)
    assert gate.authenticate(rauth) == (None, "STALE_RADAR_SEQ")
    # A spoofed status replaces nothing: the one held before it lost its authenticator.
    spoof_arb, spoof = _status(6, cc.RadarState.IDLE)
    gate.offer(cc.decode(arb, payload), payload)
    assert gate.offer(cc.decode(spoof_arb, spoof), spoof) == "UNAUTHENTICATED"
    assert gate.authenticate(cc.decode(*signer.authenticator(arb, payload)))[1] == "BAD_RADAR_MAC"
    # An authenticator with nothing before it.
    assert gate.authenticate(rauth) == (None, "AUTH_ORPHAN")


def test_gate_refuses_a_replayed_session_announcement() -> None:
    """RADAR_SESSION + its RAUTH replayed inside the session must not restart its sequence."""
    gate, signer = _gate_with_session()
    arb, payload = _session_frame()
    gate.offer(cc.decode(arb, payload), payload)
    replay = ss.RadarSigner(KEY, ss.session_bytes(HOST_NONCE, RADAR_NONCE))  # seq 1 again
    assert gate.authenticate(cc.decode(*replay.authenticator(arb, payload))) == (
        None,
        "UNEXPECTED_SESSION",
    )


def test_gate_refuses_frames_of_another_session_or_key() -> None:
    gate, _ = _gate_with_session()
    arb, payload = _status(5)
    for signer in (
        ss.RadarSigner(KEY, ss.session_bytes(HOST_NONCE, RADAR_NONCE + 1)),  # older session
        ss.RadarSigner(secoc.SecOcKey(bytes(16)), ss.session_bytes(HOST_NONCE, RADAR_NONCE)),
    ):
        gate.offer(cc.decode(arb, payload), payload)
        assert gate.authenticate(cc.decode(*signer.authenticator(arb, payload))) == (
            None,
            "BAD_RADAR_MAC",
        )


def test_radar_sessions_promote_a_proposal_only_on_an_authenticated_frame() -> None:
    sessions = ss.RadarSessions(secoc.FreshnessVerifier(KEY))
    _, mine = sessions.propose(HOST_NONCE)
    _, strangers = sessions.propose(0x99)  # a foreign SYNC right after ours
    assert sessions.current is None
    arb, payload = cc.encode("RADAR_CMD", {"CMD": cc.Command.STOP}, 1)
    auth = cc.decode(*secoc.authenticator(KEY, arb, payload, 1, 1, mine.session))
    assert sessions.verify(arb, payload, auth.int("FV_LSB"), auth.int("MAC")) is secoc.AuthResult.OK
    assert sessions.current is mine and not sessions.pending
    # A later foreign SYNC only proposes: the current session keeps verifying.
    sessions.propose(0x77)
    auth = cc.decode(*secoc.authenticator(KEY, arb, payload, 1, 2, mine.session))
    assert sessions.verify(arb, payload, auth.int("FV_LSB"), auth.int("MAC")) is secoc.AuthResult.OK
    assert sessions.current is mine
    sessions.close()
    auth = cc.decode(*secoc.authenticator(KEY, arb, payload, 1, 3, mine.session))
    assert (
        sessions.verify(arb, payload, auth.int("FV_LSB"), auth.int("MAC"))
        is secoc.AuthResult.BAD_MAC
    )
    assert strangers is not mine


@pytest.mark.parametrize("raw", [b"0123456789abcdef", b"ABCDEFGHIJKLMNOP", b"secret-key-16byt"])
def test_sixteen_printable_bytes_are_an_ambiguous_key(raw: bytes) -> None:
    with pytest.raises(ConfigError, match="ambiguous"):
        secoc.parse_key(raw, "file k")
    assert secoc.parse_key(bytes(range(16)), "file k") == secoc.SecOcKey(bytes(range(16)))


def test_named_freshness_file_must_exist_and_host_counter_keeps_its_own(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        secoc.FreshnessStore(tmp_path / "typo.fv").load(create=False)
    with pytest.raises(ConfigError, match="nor its directory"):
        secoc.FreshnessStore(tmp_path / "no" / "dir.fv").load()
    store = secoc.FreshnessStore(tmp_path / "host.fv")
    counter = secoc.FreshnessCounter(store)
    counter.sync(0)
    assert [counter.next() for _ in range(3)] == [1, 2, 3] and store.load() == 3
    again = secoc.FreshnessCounter(store)  # after a restart, the radar says 0 again
    again.sync(0)
    assert again.next() == 4
