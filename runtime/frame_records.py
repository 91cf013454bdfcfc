"""The records of reassembly: a delivered frame, a dropped one, a frame being assembled."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.adc import IqArray, unpack_frame
from deeperradar.hwconfig.profile import Profile
from deeperradar.hwconfig.udp_packets import FRAME_HEADER_NBYTES, FrameHeader

from .stats import DropReason


@dataclass(frozen=True)
class AssembledFrame:
    """One complete frame record as it came off the wire, with receive-time stamps."""

    header: FrameHeader
    record: bytearray  # header + ADC, wire layout
    byte_offset: int  # stream offset of the record's first byte
    first_ns: int  # receiver time.time_ns() of the frame's first datagram
    complete_ns: int  # ... of its last datagram
    n_packets: int

    @property
    def frame_counter(self) -> int:
        return self.header.frame_counter

    @property
    def rx(self) -> tuple[int, ...]:
        return self.header.rx

    @property
    def tx(self) -> tuple[int, ...]:
        """The Tx that transmitted the frame (header ``tx_mask``), ascending."""
        return self.header.tx

    @property
    def adc_bytes(self) -> memoryview:
        """The ADC bytes (``hwconfig.adc`` wire layout), zero-copy (no MAC trailer)."""
        return memoryview(self.record)[
            FRAME_HEADER_NBYTES : FRAME_HEADER_NBYTES + self.header.adc_nbytes
        ]

    def iq(self, profile: Profile) -> IqArray:
        """int16 I/Q (n_chirp, n_sample, n_r, 2)."""
        return unpack_frame(self.adc_bytes, profile, len(self.rx))

    @property
    def transport_latency_s(self) -> float:
        """Sender timestamp to last datagram (same-host clocks, or synchronised ones)."""
        return (self.complete_ns - self.header.timestamp_ns) / 1e9


@dataclass(frozen=True)
class FrameDrop:
    """A frame that will never be delivered, and why (``count`` > 1 for a counter gap)."""

    reason: DropReason
    frame_counter: int | None
    detail: str
    count: int = 1


Result = AssembledFrame | FrameDrop
Ident = tuple[int, int]  # (frame counter, sender timestamp): one frame of the stream


@dataclass
class Partial:
    header: FrameHeader
    start: int
    end: int
    buf: bytearray | None  # None when the frame is already condemned (wrong Rx, ...)
    seen: npt.NDArray[np.bool_]  # one flag per packet slot
    first_ns: int
    last_ns: int
    nbytes: int = 0
    n_packets: int = 0

    @property
    def ident(self) -> Ident:
        return self.header.frame_counter, self.header.timestamp_ns

    @property
    def key(self) -> tuple[int, Ident]:
        return self.start, self.ident
