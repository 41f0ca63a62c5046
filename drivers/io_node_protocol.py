"""Wire protocol of the CAN I/O node (the board that counts the four encoders and drives
the two brake amplifiers), version 2. The single source of truth is ``io_node.dbc`` beside
this file; this module packs and unpacks the same frames with precompiled ``struct`` layouts
for the 1 kHz path, and ``tests/test_io_node_protocol.py`` proves it agrees with cantools'
decoding of the DBC, field by field.

ID scheme (standard 11-bit IDs; lower is more urgent on the bus):

====== ================ ========= ========= ===============================================
ID     frame            sender    period    content
====== ================ ========= ========= ===============================================
0x120  ENCODER_WHEELS   node      1 ms      2 × u16 wheel counts, u16 tick, u8 status, CRC
0x121  ENCODER_PIVOTS   node      1 ms      2 × u16 pivot counts, u16 tick, u8 status, CRC
0x122  BRAKE_STATUS     node      1 ms      2 × u16 coil current (0.1 mA), u16 tick,
                                            2 × u3 fault, u2 node state, CRC
0x123  IMU_MOTION       node      4 ms      i16 yaw rate (1 mrad/s), 2 × i16 specific
                                            force x, y (5 mm/s²), u8 tick (low byte), CRC
0x200  BRAKE_SETPOINT   host      1 ms      2 × u16 setpoint (0.1 mA), u8 sequence,
                                            u8 enable, u8 reserved, CRC
0x500  NODE_CONFIG      host      on demand u16 watchdog (ms), u16 safe current (0.1 mA),
                                            u8 counter reset, u16 reserved, CRC
0x501  NODE_CONFIG_ACK  node      on demand echo of the applied values, u8 result, u16 tick, CRC
0x700  NODE_HEARTBEAT   node      100 ms    u8 state, u8 fault bits, u16 watchdog trips,
                                            u8 sequence gaps, u16 tick, CRC
====== ================ ========= ========= ===============================================

All little-endian (Intel). Counts are unsigned 16-bit and wrap (the host unwraps them: at
10 000 counts/rev a wheel turns about 80 counts per millisecond, far from half the range).

**End-to-end protection** (AUTOSAR E2E profile 1 style): byte 7 of every frame is a
CRC-8/SAE-J1850 over the *data ID* — the frame's CAN ID, two bytes little-endian — and
bytes 0–6, so a frame cannot pass for another ID's, and a corrupted payload is refused above
the CAN controller too. Every node frame carries the node's **tick**: its own 1 ms clock when
the frame's values were latched, which advances by one each node cycle; it is the frame's
E2E counter and its source time. A repeated tick is not a new sample, a tick that goes back
is a frame out of order (a replay, or a second sender), and the host measures a sample's age
and every rate from ticks, not from when the host happened to read the frame.

The node's watchdog: with no valid BRAKE_SETPOINT (right ID, length and CRC) for the
configured timeout it applies the safe current by itself and reports node state ``safe``.
The CRC is not a secret: a program on the robot's computer can forge a valid frame. What
catches that (current readback, ticks going back) is in docs/threat-model.md.
"""

from __future__ import annotations

import struct
from pathlib import Path

# a frame's data bytes (python-can's Message.data is a bytearray)
Data = bytes | bytearray

DBC_PATH = Path(__file__).with_name("io_node.dbc")
PROTOCOL_VERSION = 2

ENCODER_WHEELS_ID = 0x120
ENCODER_PIVOTS_ID = 0x121
BRAKE_STATUS_ID = 0x122
IMU_MOTION_ID = 0x123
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
ENCODER_STATUS_MASK = 0x0F                  # the decoder's bits of a status byte
# ENCODER_PIVOTS' status byte also carries the handle's grip switch, latched with the
# counts (the frame's E2E covers it, and no frame more loads the bus)
GRIP_A = 0x10                               # channel A (normally open): 1 = closed
GRIP_B = 0x20                               # channel B (normally closed): 1 = closed
RESET_BUTTON = 0x40                         # the node's reset button: 1 = held down
PIVOT_STATUS_RESERVED = 0x80                # must be 0: a frame with it set is refused
# BRAKE_STATUS fault bits, per amplifier
AMP_OVERCURRENT, AMP_OPEN_COIL, AMP_OVERTEMP = 0x1, 0x2, 0x4

NODE_CONFIG_ID = 0x500
NODE_CONFIG_ACK_ID = 0x501
NODE_HEARTBEAT_ID = 0x700

COUNTER_BITS = 16
COUNTER_MASK = (1 << COUNTER_BITS) - 1
TICK_S = 0.001                  # the node's clock: one tick per node cycle
TICK_MODULUS = 1 << 16
CURRENT_LSB_A = 0.0001          # 0.1 mA per bit, 6.5535 A full scale
GYRO_LSB_RAD_S = 0.001          # IMU_MOTION: 1 mrad/s per bit, ±32.767 rad/s (±1877 °/s)
ACCEL_LSB_M_S2 = 0.005          # 5 mm/s² per bit, ±163.8 m/s² (±16.7 g)
# IMU_MOTION goes out every this many ticks (250 Hz): at 1 kHz it would take the classic
# bus from 54.1 % to 67.6 %, beyond the 60 % target (docs/protocols.md, "Bus load")
IMU_PERIOD_TICKS = 4

NODE_BOOT, NODE_SAFE, NODE_ACTIVE, NODE_FAULT = 0, 1, 2, 3

_ENCODER = struct.Struct("<HHHBB")     # ENCODER_WHEELS / ENCODER_PIVOTS
_STATUS = struct.Struct("<HHHBB")      # BRAKE_STATUS (byte 6: faults and node state)
_SETPOINT = struct.Struct("<HHBBBB")   # BRAKE_SETPOINT
_CONFIG = struct.Struct("<HHBHB")      # NODE_CONFIG
_CONFIG_ACK = struct.Struct("<HHBHB")  # NODE_CONFIG_ACK
_HEARTBEAT = struct.Struct("<BBHBHB")  # NODE_HEARTBEAT
_IMU = struct.Struct("<hhhBB")         # IMU_MOTION


def _crc8_table() -> bytes:
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


_CRC8 = _crc8_table()


def crc8(data: Data, length: int = 7, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) of the first ``length`` bytes;
    ``init`` continues a CRC (the register before the final xor)."""
    crc = init
    table = _CRC8
    for k in range(length):
        crc = table[crc ^ data[k]]
    return crc ^ 0xFF


def _id_register(frame_id: int) -> int:
    """The CRC register after the data ID's two bytes (precomputed per frame ID)."""
    table = _CRC8
    return table[table[0xFF ^ (frame_id & 0xFF)] ^ (frame_id >> 8)]


_ID_REGISTER = {frame_id: _id_register(frame_id) for frame_id in (
    ENCODER_WHEELS_ID, ENCODER_PIVOTS_ID, BRAKE_STATUS_ID, IMU_MOTION_ID, BRAKE_SETPOINT_ID,
    NODE_CONFIG_ID,
    NODE_CONFIG_ACK_ID, NODE_HEARTBEAT_ID)}


def e2e_crc(frame_id: int, data: Data) -> int:
    """The E2E CRC of a frame: CRC-8/SAE-J1850 over the data ID (little-endian) and bytes
    0–6."""
    crc = _ID_REGISTER.get(frame_id)
    if crc is None:
        crc = _id_register(frame_id)
    table = _CRC8
    for k in range(7):
        crc = table[crc ^ data[k]]
    return crc ^ 0xFF


def e2e_ok(frame_id: int, data: Data) -> bool:
    return data[7] == e2e_crc(frame_id, data)


def current_to_raw(current_a: float) -> int:
    raw = int(current_a / CURRENT_LSB_A + 0.5)
    return 0 if raw < 0 else (0xFFFF if raw > 0xFFFF else raw)


def tick_delta(tick: int, last: int) -> int:
    """Signed difference of two 16-bit ticks, in −32768…32767."""
    return ((tick - last + 0x8000) & 0xFFFF) - 0x8000


# ------------------------------------------------------------------------ node → host


def unpack_encoder(data: Data) -> tuple[int, int, int, int]:
    """ENCODER_WHEELS / ENCODER_PIVOTS → (count_0, count_1, tick, status); the CRC is
    :func:`e2e_ok`'s."""
    c0, c1, tick, status, _ = _ENCODER.unpack_from(data)
    return c0, c1, tick, status


def pivot_status(decoder_status: int, grip_a: bool, grip_b: bool,
                 reset_button: bool = False) -> int:
    """ENCODER_PIVOTS' status byte: the decoder's bits, the grip switch's channels and the
    reset button."""
    return ((decoder_status & ENCODER_STATUS_MASK) | (GRIP_A if grip_a else 0)
            | (GRIP_B if grip_b else 0) | (RESET_BUTTON if reset_button else 0))


def pack_encoder(out: bytearray, frame_id: int, count_0: int, count_1: int, tick: int,
                 status: int) -> None:
    _ENCODER.pack_into(out, 0, count_0 & COUNTER_MASK, count_1 & COUNTER_MASK, tick & 0xFFFF,
                       status & 0xFF, 0)
    out[7] = e2e_crc(frame_id, out)


def unpack_status(data: Data) -> tuple[float, float, int, int, int, int]:
    """BRAKE_STATUS → (current_0 A, current_1 A, tick, fault_0, fault_1, node_state)."""
    i0, i1, tick, bits, _ = _STATUS.unpack_from(data)
    return i0 * CURRENT_LSB_A, i1 * CURRENT_LSB_A, tick, bits & 7, (bits >> 3) & 7, bits >> 6


def pack_status(out: bytearray, current_0: float, current_1: float, tick: int, fault_0: int,
                fault_1: int, node_state: int) -> None:
    bits = (fault_0 & 7) | ((fault_1 & 7) << 3) | ((node_state & 3) << 6)
    _STATUS.pack_into(out, 0, current_to_raw(current_0), current_to_raw(current_1),
                      tick & 0xFFFF, bits, 0)
    out[7] = e2e_crc(BRAKE_STATUS_ID, out)


def _i16(value: float, lsb: float) -> int:
    raw = round(value / lsb) if value == value else 0x7FFF       # (NaN: full scale)
    return -0x8000 if raw < -0x8000 else (0x7FFF if raw > 0x7FFF else raw)


def pack_imu(out: bytearray, gyro_z_rad_s: float, accel_x_m_s2: float, accel_y_m_s2: float,
             tick: int) -> None:
    """IMU_MOTION: the yaw rate and the floor-plane specific force (saturating at full
    scale), the low byte of the tick the sample was latched at, the E2E CRC."""
    _IMU.pack_into(out, 0, _i16(gyro_z_rad_s, GYRO_LSB_RAD_S), _i16(accel_x_m_s2, ACCEL_LSB_M_S2),
                   _i16(accel_y_m_s2, ACCEL_LSB_M_S2), tick & 0xFF, 0)
    out[7] = e2e_crc(IMU_MOTION_ID, out)


def unpack_imu(data: Data) -> tuple[float, float, float, int]:
    """IMU_MOTION → (yaw rate rad/s, specific force x, y m/s², tick low byte)."""
    g, ax, ay, tick, _ = _IMU.unpack_from(data)
    return g * GYRO_LSB_RAD_S, ax * ACCEL_LSB_M_S2, ay * ACCEL_LSB_M_S2, tick


def unpack_heartbeat(data: Data) -> tuple[int, int, int, int, int]:
    """NODE_HEARTBEAT → (node_state, fault_bits, watchdog_trips, sequence_gaps, tick)."""
    state, faults, trips, gaps, tick, _ = _HEARTBEAT.unpack_from(data)
    return state, faults, trips, gaps, tick


def pack_heartbeat(out: bytearray, node_state: int, fault_bits: int, watchdog_trips: int,
                   sequence_gaps: int, tick: int) -> None:
    _HEARTBEAT.pack_into(out, 0, node_state & 0xFF, fault_bits & 0xFF, watchdog_trips & 0xFFFF,
                         min(sequence_gaps, 0xFF), tick & 0xFFFF, 0)
    out[7] = e2e_crc(NODE_HEARTBEAT_ID, out)


def unpack_config_ack(data: Data) -> tuple[int, float, int]:
    """NODE_CONFIG_ACK → (watchdog_timeout_ms, safe_current A, result)."""
    wd, safe, result, _, _ = _CONFIG_ACK.unpack_from(data)
    return wd, safe * CURRENT_LSB_A, result


def pack_config_ack(out: bytearray, watchdog_ms: int, safe_current_a: float, result: int,
                    tick: int = 0) -> None:
    _CONFIG_ACK.pack_into(out, 0, watchdog_ms & 0xFFFF, current_to_raw(safe_current_a),
                          result & 0xFF, tick & 0xFFFF, 0)
    out[7] = e2e_crc(NODE_CONFIG_ACK_ID, out)


# ------------------------------------------------------------------------ host → node


def pack_setpoint(out: bytearray, current_0: float, current_1: float, sequence: int,
                  enable: bool) -> None:
    """BRAKE_SETPOINT into a preallocated 8-byte buffer, the E2E CRC in byte 7."""
    _SETPOINT.pack_into(out, 0, current_to_raw(current_0), current_to_raw(current_1),
                        sequence & 0xFF, 1 if enable else 0, 0, 0)
    out[7] = e2e_crc(BRAKE_SETPOINT_ID, out)


def unpack_setpoint(data: Data) -> tuple[float, float, int, int, bool]:
    """BRAKE_SETPOINT → (setpoint_0 A, setpoint_1 A, sequence, enable, crc_ok)."""
    i0, i1, seq, enable, _, _ = _SETPOINT.unpack_from(data)
    return (i0 * CURRENT_LSB_A, i1 * CURRENT_LSB_A, seq, enable,
            e2e_ok(BRAKE_SETPOINT_ID, data))


def pack_config(out: bytearray, watchdog_ms: int, safe_current_a: float,
                counter_reset: bool = False) -> None:
    _CONFIG.pack_into(out, 0, watchdog_ms & 0xFFFF, current_to_raw(safe_current_a),
                      1 if counter_reset else 0, 0, 0)
    out[7] = e2e_crc(NODE_CONFIG_ID, out)


def unpack_config(data: Data) -> tuple[int, float, int, bool]:
    """NODE_CONFIG → (watchdog_timeout_ms, safe_current A, counter_reset, crc_ok)."""
    wd, safe, reset, _, _ = _CONFIG.unpack_from(data)
    return wd, safe * CURRENT_LSB_A, reset, e2e_ok(NODE_CONFIG_ID, data)


# ------------------------------------------------------------------------- bus load


def frame_bits(data_bytes: int, extended: bool = False, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one classic CAN data frame, with worst-case bit stuffing
    (one stuff bit per 4 bits of the stuffed region: SOF through CRC) and 3 bits of
    interframe space."""
    header = 1 + (32 if extended else 12) + (2 if extended else 2) + 4   # SOF, id+RTR, IDE/r, DLC
    stuffed = header + 8 * data_bytes + 15                                 # … through CRC
    stuff = (stuffed - 1) // 4 if worst_case_stuffing else 0
    return stuffed + stuff + 1 + 2 + 7 + 3                                 # CRC del, ACK, EOF, IFS
