"""Bus time of CAN frames and the worst-case bus load of a DBC, for classical CAN and CAN FD. Pure.

The bit rates come from the DBC (the single source of truth): ``Baudrate`` is the nominal (arbitration) rate;
a DBC with ``BusType "CAN FD"`` also carries ``BaudrateCANFD``, the data-phase rate (Vector's attribute
names). Frame lengths follow ISO 11898-1:2015, worst-case bit stuffing included:

Classical data frame, n data bytes (Davis, Burns, Bril, Lukkien 2007, with the 3-bit interframe space)::

    11-bit ID: 47 + 8n bits + floor((34 + 8n - 1) / 4) stuff bits   (8 bytes: 111 + 24 = 135)
    29-bit ID: 67 + 8n bits + floor((54 + 8n - 1) / 4) stuff bits

CAN FD frame, n data bytes (one of 0..8, 12, 16, 20, 24, 32, 48, 64), with the bit-rate switch (BRS):

- nominal rate: the arbitration field SOF, ID, RRS, IDE, FDF, res, BRS (17 bits; 36 with a 29-bit ID) and
  the dynamic stuff bits inserted before BRS, then CRC delimiter, ACK slot, ACK delimiter, EOF (7) and the
  interframe space (3): 13 bits;
- data rate: ESI, DLC (4), the data (8n), the dynamic stuff bits from BRS on (dynamic stuffing covers SOF to
  the end of the data: floor((L - 1) / 4) stuff bits for its L bits), then the CRC field: the stuff count (4),
  the CRC (17 bits up to 16 data bytes, 21 above) and its fixed stuff bits (one before the stuff count and one
  after every 4th bit: 6 for CRC-17, 7 for CRC-21).

Without BRS every bit is at the nominal rate. The bit-rate switch is taken at the BRS and CRC-delimiter bit
boundaries (each counted in one phase: the half-bit of each that the real switch moves is ignored).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["FD_LENGTHS", "BusProfile", "classical_frame_bits", "fd_frame_bits", "worst_case_load"]

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_NOMINAL_TAIL = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, interframe space


def _stuff(n_bits: int) -> int:
    """Worst-case dynamic stuff bits in ``n_bits`` stuffed bits: one after the 5th, then one every 4th."""
    return max(0, (n_bits - 1) // 4)


def classical_frame_bits(n_bytes: int, extended: bool = False, stuffing: bool = True) -> int:
    """Bits on the wire of one classical data frame with ``n_bytes`` bytes (worst-case stuffing if asked),
    interframe space included."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"a classical CAN frame carries 0..8 bytes, not {n_bytes}")
    fixed, stuffed = (67, 54) if extended else (47, 34)
    return fixed + 8 * n_bytes + (_stuff(stuffed + 8 * n_bytes) if stuffing else 0)


def fd_frame_bits(n_bytes: int, extended: bool = False, brs: bool = True) -> tuple[int, int]:
    """(bits at the nominal rate, bits at the data rate) of one CAN FD frame with ``n_bytes`` data bytes,
    worst-case stuffing and interframe space included. Without ``brs`` the data bits are at the nominal rate
    too (the sum is what matters then)."""
    if n_bytes not in FD_LENGTHS:
        raise ValueError(f"a CAN FD frame carries one of {FD_LENGTHS} bytes, not {n_bytes}")
    arbitration = 36 if extended else 17  # SOF, ID (+ SRR, IDE, ID ext), RRS, IDE, FDF, res, BRS
    before_brs = _stuff(arbitration - 1)  # stuff bits inserted before the BRS bit
    control_and_data = 1 + 4 + 8 * n_bytes  # ESI, DLC, data
    dynamic = _stuff(arbitration + control_and_data)
    crc = 17 if n_bytes <= 16 else 21
    crc_field = 4 + crc  # stuff count (3-bit Gray code + parity), CRC
    fixed_stuff = 1 + (crc_field - 1) // 4
    nominal = arbitration + before_brs + _NOMINAL_TAIL
    data = control_and_data + (dynamic - before_brs) + crc_field + fixed_stuff
    return nominal, data


@dataclass(frozen=True)
class BusProfile:
    """A bus's frame format and bit rates: classical CAN (``data_bps`` None) or CAN FD."""

    nominal_bps: int
    data_bps: int | None = None

    def __post_init__(self) -> None:
        if self.nominal_bps <= 0 or (self.data_bps is not None and self.data_bps <= 0):
            raise ValueError(f"bit rates must be positive, got {self.nominal_bps}, {self.data_bps}")

    @property
    def is_fd(self) -> bool:
        return self.data_bps is not None

    @property
    def name(self) -> str:
        if self.data_bps is None:
            return f"CAN {self.nominal_bps // 1000} kbit/s"
        return f"CAN FD {self.nominal_bps // 1000} kbit/s / {self.data_bps / 1e6:g} Mbit/s"

    def frame_time_s(self, n_bytes: int, *, is_fd: bool = False, brs: bool = True,
                     extended: bool = False) -> float:
        """Worst-case time one frame of ``n_bytes`` occupies this bus (an FD frame needs an FD bus)."""
        if not is_fd:
            return classical_frame_bits(n_bytes, extended) / self.nominal_bps
        if self.data_bps is None:
            raise ValueError("a CAN FD frame on a classical CAN bus")
        nominal, data = fd_frame_bits(n_bytes, extended, brs)
        return nominal / self.nominal_bps + data / (self.data_bps if brs else self.nominal_bps)


def worst_case_load(profile: BusProfile,
                    frames: Iterable[tuple[int, float, bool, bool, bool]]) -> float:
    """Worst-case load (0..1) of cyclic frames given as (bytes, period s, is_fd, brs, extended)."""
    return sum(profile.frame_time_s(n, is_fd=fd, brs=brs, extended=ext) / period
               for n, period, fd, brs, ext in frames)
