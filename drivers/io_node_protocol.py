"""Wire protocol of the CAN I/O node (the board that counts the four encoders and drives
the two brake amplifiers). The single source of truth is ``io_node.dbc`` beside this file;
this module packs and unpacks the same frames with precompiled ``struct`` layouts for the
1 kHz path, and ``tests/test_io_node_protocol.py`` proves it agrees with cantools' decoding
of the DBC, field by field.

ID scheme (standard 11-bit IDs; lower is more urgent on the bus):

====== ================ ========= ========= ===============================================
ID     frame            sender    period    content
====== ================ ========= ========= ===============================================
0x120  ENCODER_WHEELS   node      1 ms      2 × u24 wheel counts, u8 sequence, u8 status
0x121  ENCODER_PIVOTS   node      1 ms      2 × u24 pivot counts, u8 sequence, u8 status
0x122  BRAKE_STATUS     node      1 ms      2 × u16 coil current (0.1 mA), 2 × u8 fault,
                                            u8 sequence, u8 node state
0x200  BRAKE_SETPOINT   host      1 ms      2 × u16 setpoint (0.1 mA), u8 sequence,
                                            u8 enable, u8 reserved, u8 CRC-8
0x500  NODE_CONFIG      host      on demand u16 watchdog (ms), u16 safe current (0.1 mA),
                                            u8 counter reset, u16 reserved, u8 CRC-8
0x501  NODE_CONFIG_ACK  node      on demand echo of the applied values, u8 result
0x700  NODE_HEARTBEAT   node      100 ms    u8 state, u8 fault bits, u16 watchdog trips,
                                            u16 sequence gaps, u16 uptime (10 ms)
====== ================ ========= ========= ===============================================

All little-endian (Intel). Counters wrap at 2^24. The node's watchdog: with no valid
BRAKE_SETPOINT (right ID, length and CRC) for the configured timeout it applies the safe
current by itself and reports node state ``safe``.
"""

from __future__ import annotations

import struct
from pathlib import Path

# a frame's data bytes (python-can's Message.data is a bytearray)
Data = bytes | bytearray

DBC_PATH = Path(__file__).with_name("io_node.dbc")

ENCODER_WHEELS_ID = 0x120
ENCODER_PIVOTS_ID = 0x121
BRAKE_STATUS_ID = 0x122
BRAKE_SETPOINT_ID = 0x200
# Linux kernel CAN error frames (include/uapi/linux/can/error.h): class bits in the ID
CAN_ERR_CRTL = 0x004            # controller problems, details in data[1]
CAN_ERR_PROT = 0x008            # protocol violations
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

# ENCODER_* status bits (the node's quadrature decoder)
ENCODER_STATUS_ILLEGAL_TRANSITION = 0x01    # both channels changed at once: counts lost
ENCODER_STATUS_SIGNAL_LOST = 0x02           # a channel stuck or disconnected

NODE_CONFIG_ID = 0x500
NODE_CONFIG_ACK_ID = 0x501
NODE_HEARTBEAT_ID = 0x700

COUNTER_BITS = 24
COUNTER_MASK = (1 << COUNTER_BITS) - 1
CURRENT_LSB_A = 0.0001          # 0.1 mA per bit, 6.5535 A full scale

NODE_BOOT, NODE_SAFE, NODE_ACTIVE, NODE_FAULT = 0, 1, 2, 3

_WORD = struct.Struct("<Q")            # the encoder frames: one 64-bit word of bit fields
_STATUS = struct.Struct("<HHBBBB")     # BRAKE_STATUS
_SETPOINT = struct.Struct("<HHBBBB")   # BRAKE_SETPOINT
_CONFIG = struct.Struct("<HHBHB")      # NODE_CONFIG
_CONFIG_ACK = struct.Struct("<HHB3s")  # NODE_CONFIG_ACK
_HEARTBEAT = struct.Struct("<BBHHH")   # NODE_HEARTBEAT


def _crc8_table() -> bytes:
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


_CRC8 = _crc8_table()


def crc8(data: Data, length: int = 7) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) of the first ``length`` bytes."""
    crc = 0xFF
    table = _CRC8
    for k in range(length):
        crc = table[crc ^ data[k]]
    return crc ^ 0xFF


def current_to_raw(current_a: float) -> int:
    raw = int(current_a / CURRENT_LSB_A + 0.5)
    return 0 if raw < 0 else (0xFFFF if raw > 0xFFFF else raw)


# ------------------------------------------------------------------------ node → host


def unpack_encoder(data: Data) -> tuple[int, int, int, int]:
    """ENCODER_WHEELS / ENCODER_PIVOTS → (count_0, count_1, sequence, status)."""
    word: int = _WORD.unpack_from(data)[0]
    return word & COUNTER_MASK, (word >> 24) & COUNTER_MASK, (word >> 48) & 0xFF, word >> 56


def pack_encoder(out: bytearray, count_0: int, count_1: int, sequence: int, status: int) -> None:
    _WORD.pack_into(out, 0, (count_0 & COUNTER_MASK) | ((count_1 & COUNTER_MASK) << 24)
                    | ((sequence & 0xFF) << 48) | ((status & 0xFF) << 56))


def unpack_status(data: Data) -> tuple[float, float, int, int, int, int]:
    """BRAKE_STATUS → (current_0 A, current_1 A, fault_0, fault_1, sequence, node_state)."""
    i0, i1, f0, f1, seq, state = _STATUS.unpack_from(data)
    return i0 * CURRENT_LSB_A, i1 * CURRENT_LSB_A, f0, f1, seq, state


def pack_status(out: bytearray, current_0: float, current_1: float, fault_0: int, fault_1: int,
                sequence: int, node_state: int) -> None:
    _STATUS.pack_into(out, 0, current_to_raw(current_0), current_to_raw(current_1),
                      fault_0 & 0xFF, fault_1 & 0xFF, sequence & 0xFF, node_state & 0xFF)


def unpack_heartbeat(data: Data) -> tuple[int, int, int, int, int]:
    """NODE_HEARTBEAT → (node_state, fault_bits, watchdog_trips, sequence_gaps, uptime_10ms)."""
    return _HEARTBEAT.unpack_from(data)


def pack_heartbeat(out: bytearray, node_state: int, fault_bits: int, watchdog_trips: int,
                   sequence_gaps: int, uptime_10ms: int) -> None:
    _HEARTBEAT.pack_into(out, 0, node_state & 0xFF, fault_bits & 0xFF, watchdog_trips & 0xFFFF,
                         sequence_gaps & 0xFFFF, uptime_10ms & 0xFFFF)


def unpack_config_ack(data: Data) -> tuple[int, float, int]:
    """NODE_CONFIG_ACK → (watchdog_timeout_ms, safe_current A, result)."""
    wd, safe, result, _ = _CONFIG_ACK.unpack_from(data)
    return wd, safe * CURRENT_LSB_A, result


def pack_config_ack(out: bytearray, watchdog_ms: int, safe_current_a: float, result: int) -> None:
    _CONFIG_ACK.pack_into(out, 0, watchdog_ms & 0xFFFF, current_to_raw(safe_current_a),
                          result & 0xFF, b"\0\0\0")


# ------------------------------------------------------------------------ host → node


def pack_setpoint(out: bytearray, current_0: float, current_1: float, sequence: int,
                  enable: bool) -> None:
    """BRAKE_SETPOINT into a preallocated 8-byte buffer, CRC-8 in byte 7."""
    _SETPOINT.pack_into(out, 0, current_to_raw(current_0), current_to_raw(current_1),
                        sequence & 0xFF, 1 if enable else 0, 0, 0)
    out[7] = crc8(out)


def unpack_setpoint(data: Data) -> tuple[float, float, int, int, bool]:
    """BRAKE_SETPOINT → (setpoint_0 A, setpoint_1 A, sequence, enable, checksum_ok)."""
    i0, i1, seq, enable, _, checksum = _SETPOINT.unpack_from(data)
    return i0 * CURRENT_LSB_A, i1 * CURRENT_LSB_A, seq, enable, checksum == crc8(data)


def pack_config(out: bytearray, watchdog_ms: int, safe_current_a: float,
                counter_reset: bool = False) -> None:
    _CONFIG.pack_into(out, 0, watchdog_ms & 0xFFFF, current_to_raw(safe_current_a),
                      1 if counter_reset else 0, 0, 0)
    out[7] = crc8(out)


def unpack_config(data: Data) -> tuple[int, float, int, bool]:
    """NODE_CONFIG → (watchdog_timeout_ms, safe_current A, counter_reset, checksum_ok)."""
    wd, safe, reset, _, checksum = _CONFIG.unpack_from(data)
    return wd, safe * CURRENT_LSB_A, reset, checksum == crc8(data)


# ------------------------------------------------------------------------- bus load


def frame_bits(data_bytes: int, extended: bool = False, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one classic CAN data frame, with worst-case bit stuffing
    (one stuff bit per 4 bits of the stuffed region: SOF through CRC) and 3 bits of
    interframe space."""
    header = 1 + (32 if extended else 12) + (2 if extended else 2) + 4   # SOF, id+RTR, IDE/r, DLC
    stuffed = header + 8 * data_bytes + 15                                 # … through CRC
    stuff = (stuffed - 1) // 4 if worst_case_stuffing else 0
    return stuffed + stuff + 1 + 2 + 7 + 3                                 # CRC del, ACK, EOF, IFS
