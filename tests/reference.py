"""Independent references the tests check hil against, written from the standards, not from hil's code."""

from __future__ import annotations


def crc8_sae_j1850(data: bytes) -> int:
    """Bitwise CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, MSB first (hil's is table-driven)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def e2e_crc(frame_id: int, data: bytes, crc_byte: int = 0) -> int:
    """The rig's E2E CRC: over the data ID (low, high byte) and the payload without its CRC byte."""
    payload = bytes(data)
    return crc8_sae_j1850(bytes((frame_id & 0xFF, frame_id >> 8)) + payload[:crc_byte] + payload[crc_byte + 1:])
