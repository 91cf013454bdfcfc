"""ADC stream authenticity: a MAC on every frame record, under the SecOC session.

The CAN configuration path is SecOC-protected (``hwconfig.secoc``, ``hwconfig.secoc_session``);
this module protects the data path the same way. With SecOC on, the radar appends a 16-byte
tag to every frame record (header flag ``FLAG_MAC``, layout in ``hwconfig.udp_packets``) and
the host delivers a frame only when the tag verifies:

- the ADC key of a session is ``AES-CMAC(K, "deeperradar adc key" 0x00 || session)``, ``K``
  the SecOC key and ``session`` the 10 bytes HOST_NONCE || RADAR_NONCE that every CAN MAC of
  the session covers: a frame recorded in another session never verifies;
- the tag of one record is Poly1305 over header (36 bytes, ``FLAG_MAC`` set, both CRCs in
  it) || ADC bytes, under a one-time key ``BLAKE2b-256(key=ADC key, header)``. The header
  holds the frame counter and the sender's nanosecond timestamp, so no two frames of a
  session share a one-time key (Poly1305's requirement), and a changed header bit changes
  the key, so the tag binds header and payload. Poly1305 runs at several GB/s, about half
  the CPU of the frame's CRC-32 (``bench/runtime_cpu.py`` measures it per frame).

Pure apart from the hash primitives: no sockets, no clocks.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable

from cryptography.hazmat.primitives import poly1305

from .secoc import SecOcKey

MAC_NBYTES = 16
_LABEL = b"deeperradar adc key\0"
_PERSON = b"DRADC-otk"  # BLAKE2b personalisation: this derivation and no other


class AdcMacKey:
    """The ADC key of one session; its repr shows a fingerprint, never the key."""

    __slots__ = ("_key",)

    def __init__(self, key: bytes) -> None:
        self._key = bytes(key)

    @classmethod
    def derive(cls, key: SecOcKey, session: bytes) -> AdcMacKey:
        """The session's ADC key from the SecOC key and the session's 10 challenge bytes."""
        return cls(key.cmac(_LABEL + session))

    @property
    def fingerprint(self) -> str:
        return hashlib.sha256(b"deeperradar adc key id\0" + self._key).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"AdcMacKey(fingerprint={self.fingerprint})"

    def current(self) -> AdcMacKey:
        return self  # a fixed key is its own source (``MacSource``)

    def tag(
        self, header: bytes | bytearray | memoryview, adc: bytes | bytearray | memoryview
    ) -> bytes:
        """The 16-byte tag of a record: ``header`` (36 bytes, as on the wire) then ``adc``."""
        head = bytes(header)
        otk = hashlib.blake2b(head, digest_size=32, key=self._key, person=_PERSON).digest()
        mac = poly1305.Poly1305(otk)
        mac.update(head)
        mac.update(adc)
        return mac.finalize()

    def verify(
        self,
        header: bytes | bytearray | memoryview,
        adc: bytes | bytearray | memoryview,
        tag: bytes | bytearray | memoryview,
    ) -> bool:
        return hmac.compare_digest(self.tag(header, adc), bytes(tag))


class SessionMac:
    """The ADC key of whatever session is current (``session()`` None: no session yet),
    derived once per session; both ends use one: the radar to seal, the host to verify."""

    def __init__(self, key: SecOcKey, session: Callable[[], bytes | None]) -> None:
        self._key = key
        self._session = session
        self._cached: tuple[bytes, AdcMacKey] | None = None

    def current(self) -> AdcMacKey | None:
        session = self._session()
        if session is None:
            return None
        cached = self._cached
        if cached is None or cached[0] != session:
            cached = (session, AdcMacKey.derive(self._key, session))
            self._cached = cached
        return cached[1]


MacSource = AdcMacKey | SessionMac
