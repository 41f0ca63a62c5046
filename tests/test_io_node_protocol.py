"""The I/O node's struct layouts agree with cantools' decoding of the DBC, field by field;
the E2E CRC is CRC-8/SAE-J1850 over the data ID and the payload; the bus load at 1 kHz,
computed from the DBC, is ≤ 60 %."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import io_node_protocol as p

DB = cantools.database.load_file(str(p.DBC_PATH))
u16 = st.integers(0, 0xFFFF)
u8 = st.integers(0, 255)
raw16 = st.integers(0, 0xFFFF)


def test_ids_match_the_dbc():
    for name, frame_id in (("ENCODER_WHEELS", p.ENCODER_WHEELS_ID),
                           ("ENCODER_PIVOTS", p.ENCODER_PIVOTS_ID),
                           ("BRAKE_STATUS", p.BRAKE_STATUS_ID),
                           ("IMU_MOTION", p.IMU_MOTION_ID),
                           ("BRAKE_SETPOINT", p.BRAKE_SETPOINT_ID),
                           ("NODE_CONFIG", p.NODE_CONFIG_ID),
                           ("NODE_CONFIG_ACK", p.NODE_CONFIG_ACK_ID),
                           ("NODE_HEARTBEAT", p.NODE_HEARTBEAT_ID)):
        message = DB.get_message_by_name(name)
        assert message.frame_id == frame_id and message.length == 8


def test_crc8_sae_j1850_check_value():
    assert p.crc8(b"123456789", 9) == 0x4B


def test_the_e2e_crc_covers_the_data_id_then_the_payload():
    """Profile-1 style: the CRC of the frame ID's two bytes (little-endian) followed by
    bytes 0-6, so the same payload under another ID fails."""
    data = bytes(range(1, 9))
    for frame_id in (p.ENCODER_WHEELS_ID, p.BRAKE_SETPOINT_ID, p.NODE_HEARTBEAT_ID, 0x7FF):
        whole = bytes([frame_id & 0xFF, frame_id >> 8]) + data[:7]
        assert p.e2e_crc(frame_id, data) == p.crc8(whole, 9)
    out = bytearray(8)
    p.pack_encoder(out, p.ENCODER_WHEELS_ID, 1, 2, 3, 0)
    assert p.e2e_ok(p.ENCODER_WHEELS_ID, out) and not p.e2e_ok(p.ENCODER_PIVOTS_ID, out)


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFFFF))
def test_tick_delta_is_the_signed_16_bit_difference(a, b):
    d = p.tick_delta(a, b)
    assert -0x8000 <= d < 0x8000 and (b + d) & 0xFFFF == a


@given(u16, u16, u16, u8, st.sampled_from(["ENCODER_WHEELS", "ENCODER_PIVOTS"]))
def test_encoder_frames(c0, c1, tick, status, name):
    frame_id = DB.get_message_by_name(name).frame_id
    out = bytearray(8)
    p.pack_encoder(out, frame_id, c0, c1, tick, status)
    prefix = "wheel" if name == "ENCODER_WHEELS" else "pivot"
    decoded = DB.decode_message(name, bytes(out), decode_choices=False)
    assert decoded[f"{prefix}_count_0"] == c0 and decoded[f"{prefix}_count_1"] == c1
    assert decoded["tick"] == tick and decoded["e2e_crc"] == p.e2e_crc(frame_id, out)
    signals = {f"{prefix}_count_0": c0, f"{prefix}_count_1": c1, "tick": tick,
               "status": status, "e2e_crc": out[7]}
    if name == "ENCODER_PIVOTS":
        # the status byte's high half: the grip switch's two channels (and 2 spare bits)
        signals.update(status=status & p.ENCODER_STATUS_MASK,
                       grip_a=int(bool(status & p.GRIP_A)), grip_b=int(bool(status & p.GRIP_B)),
                       reset_button=int(bool(status & p.RESET_BUTTON)),
                       inputs_reserved=status >> 7)
        assert p.pivot_status(status, bool(status & p.GRIP_A), bool(status & p.GRIP_B),
                              bool(status & p.RESET_BUTTON)) == status & 0x7F
    for key, value in signals.items():
        assert decoded[key] == value, key
    encoded = bytearray(DB.encode_message(name, signals))
    assert encoded == out and p.unpack_encoder(encoded) == (c0, c1, tick, status)
    corrupt = bytearray(out)
    corrupt[tick % 7] ^= 1 << (c0 % 8)                # any one bit flipped: the CRC sees it
    assert not p.e2e_ok(frame_id, corrupt)


@given(raw16, raw16, u16, st.integers(0, 7), st.integers(0, 7), st.integers(0, 3))
def test_brake_status_frame(i0, i1, tick, f0, f1, state):
    out = bytearray(8)
    p.pack_status(out, i0 * p.CURRENT_LSB_A, i1 * p.CURRENT_LSB_A, tick, f0, f1, state)
    d = DB.decode_message("BRAKE_STATUS", bytes(out), decode_choices=False)
    ours = p.unpack_status(out)
    assert d["current_0"] == pytest.approx(ours[0], abs=1e-9) == pytest.approx(i0 * 1e-4, abs=1e-9)
    assert d["current_1"] == pytest.approx(ours[1], abs=1e-9)
    assert (d["tick"], d["fault_0"], d["fault_1"], d["node_state"]) == ours[2:]
    assert ours[2:] == (tick, f0, f1, state)
    assert p.e2e_ok(p.BRAKE_STATUS_ID, out) and d["e2e_crc"] == out[7]


@given(raw16, raw16, u8, st.booleans())
def test_brake_setpoint_frame_and_checksum(i0, i1, seq, enable):
    out = bytearray(8)
    p.pack_setpoint(out, i0 * p.CURRENT_LSB_A, i1 * p.CURRENT_LSB_A, seq, enable)
    d = DB.decode_message("BRAKE_SETPOINT", bytes(out))
    assert d["setpoint_0"] == pytest.approx(i0 * 1e-4, abs=1e-9)
    assert d["setpoint_1"] == pytest.approx(i1 * 1e-4, abs=1e-9)
    assert d["sequence"] == seq and d["enable"] == int(enable)
    assert d["e2e_crc"] == p.e2e_crc(p.BRAKE_SETPOINT_ID, out)
    s0, s1, s, e, ok = p.unpack_setpoint(out)
    assert ok and s == seq and e == int(enable)
    corrupt = bytearray(out)
    corrupt[2] ^= 0x10
    assert p.unpack_setpoint(corrupt)[4] is False


@given(st.integers(1, 1000), raw16, st.booleans(), u16)
def test_config_frames(wd, safe, reset, tick):
    out = bytearray(8)
    p.pack_config(out, wd, safe * p.CURRENT_LSB_A, reset)
    d = DB.decode_message("NODE_CONFIG", bytes(out))
    assert d["watchdog_timeout_ms"] == wd and d["counter_reset"] == int(reset)
    assert d["safe_current"] == pytest.approx(safe * 1e-4, abs=1e-9)
    assert p.unpack_config(out)[3]
    ack = bytearray(8)
    p.pack_config_ack(ack, wd, safe * p.CURRENT_LSB_A, 0, tick)
    da = DB.decode_message("NODE_CONFIG_ACK", bytes(ack))
    assert (da["watchdog_timeout_ms"], da["result"], da["tick"]) == (wd, 0, tick)
    assert p.e2e_ok(p.NODE_CONFIG_ACK_ID, ack)


@given(st.integers(0, 3), u8, raw16, st.integers(0, 400), u16)
def test_heartbeat_frame(state, faults, trips, gaps, tick):
    out = bytearray(8)
    p.pack_heartbeat(out, state, faults, trips, gaps, tick)
    d = DB.decode_message("NODE_HEARTBEAT", bytes(out), decode_choices=False)
    assert (d["node_state"], d["fault_bits"], d["watchdog_trips"], d["sequence_gaps"],
            d["tick"]) == p.unpack_heartbeat(out) == (state, faults, trips, min(gaps, 255), tick)
    assert p.e2e_ok(p.NODE_HEARTBEAT_ID, out)


i16 = st.integers(-0x8000, 0x7FFF)


@given(i16, i16, i16, u16)
def test_imu_frame(g, ax, ay, tick):
    """IMU_MOTION agrees with the DBC field by field; the tick is its low byte; values
    beyond the field saturate (a NaN at full scale, which the HAL's range check refuses)."""
    out = bytearray(8)
    p.pack_imu(out, g * p.GYRO_LSB_RAD_S, ax * p.ACCEL_LSB_M_S2, ay * p.ACCEL_LSB_M_S2, tick)
    d = DB.decode_message("IMU_MOTION", bytes(out), decode_choices=False)
    ours = p.unpack_imu(out)
    assert d["gyro_z"] == pytest.approx(ours[0], abs=1e-9) == pytest.approx(g * 1e-3, abs=1e-9)
    assert d["accel_x"] == pytest.approx(ours[1], abs=1e-9)
    assert d["accel_y"] == pytest.approx(ours[2], abs=1e-9)
    assert d["tick"] == ours[3] == tick & 0xFF
    assert p.e2e_ok(p.IMU_MOTION_ID, out) and d["e2e_crc"] == out[7]
    p.pack_imu(out, 1e9, -1e9, float("nan"), tick)
    assert p.unpack_imu(out)[:3] == (pytest.approx(32.767), pytest.approx(-163.84),
                                     pytest.approx(163.835))


def test_setpoints_clamp_to_the_field():
    out = bytearray(8)
    p.pack_setpoint(out, -1.0, 99.0, 0, True)
    assert p.unpack_setpoint(out)[:2] == (0.0, pytest.approx(6.5535))


def test_bus_load_at_1khz_from_the_dbc():
    """Frames per second from GenMsgCycleTime, bits per frame with worst-case stuffing."""
    bits_per_s = 0.0
    for message in DB.messages:
        if message.cycle_time:
            bits_per_s += 1000.0 / message.cycle_time * p.frame_bits(message.length)
    load = bits_per_s / 1e6
    # 4 frames/ms, IMU_MOTION every 4 ms, the heartbeat every 100 ms
    assert load == pytest.approx((4 * 135 * 1000 + 250 * 135 + 10 * 135) / 1e6)
    assert load <= 0.60                                     # 57.5 % with IMU_MOTION
