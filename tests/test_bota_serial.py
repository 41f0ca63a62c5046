"""Bota serial F/T protocol: CRC, frames, sync search and resynchronisation after garbage,
CRC rejection, partial reads, and a stream over a real pty pair with pyserial."""

from __future__ import annotations

import os
import struct
import threading
import time

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from drivers import bota_serial as b

f32 = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False, width=32)


def test_crc16_x25_check_value():
    assert b.crc16_x25(b"123456789") == 0x906E
    data = bytes(range(40))
    assert b.crc16_fast(data, 3, 34) == b.crc16_x25(data, 3, 34)


@given(st.integers(0, 0xFFFF), st.lists(f32, min_size=6, max_size=6),
       st.integers(0, 2**32 - 1), f32)
def test_frame_round_trip(status, wrench, stamp, temp):
    frame = b.pack_frame(status, wrench, stamp, temp)
    assert len(frame) == b.FRAME and frame[0] == 0xAA
    p = b.FrameParser()
    assert p.feed(frame) == 1
    assert p.status == status and p.timestamp_us == stamp
    assert p.wrench == pytest.approx([struct.unpack("<f", struct.pack("<f", w))[0] for w in wrench])


def test_resync_after_garbage_and_crc_rejection():
    good = [b.pack_frame(0, [k, 0, 0, 0, 0, 0], k, 25.0) for k in range(5)]
    bad = bytearray(good[2])
    bad[10] ^= 0x01                                   # one bit flipped: CRC fails
    stream = (b"\x00\xAA\x13\xAA" + good[0] + b"garbage\xAA" + good[1] + bytes(bad)
              + good[3] + good[4])
    p = b.FrameParser()
    assert p.feed(stream) == 4
    assert p.wrench[0] == 4.0 and p.timestamp_us == 4
    assert p.crc_errors >= 1 and p.skipped > 0
    # the corrupted frame itself is rejected: after it the newest sample is still frame 1
    p = b.FrameParser()
    assert p.feed(good[1] + bytes(bad)) == 1 and p.timestamp_us == 1
    assert p.crc_errors == 1 and p.feed(good[3]) == 1 and p.timestamp_us == 3


def test_byte_by_byte_delivery():
    frames = b"".join(b.pack_frame(1, [1, 2, 3, 4, 5, 6], k, 30.0) for k in range(3))
    p = b.FrameParser()
    total = sum(p.feed(frames[i:i + 1]) for i in range(len(frames)))
    assert total == 3 and p.timestamp_us == 2 and p.status == 1
    assert len(p.buffer) == 0


def test_config_commands():
    cmds = b.config_commands(sinc=256, baud=460800)
    assert cmds[0] == b"C" and cmds[1] == b"c,1,1,0,4"
    assert cmds[2] == b"f,256,0,0,1" and cmds[-1] == b"R"
    assert b.offset_command([1, -2, 0, 0, 0, 0.5]).startswith(b"b,-1.000000,2.000000")
    with pytest.raises(ValueError, match="baud"):
        b.config_commands(baud=12345)


def test_stream_over_a_pty_pair():
    """A simulated sensor writes frames (with some garbage) into the pty's master side; the
    host reads the slave side through pyserial and parses them."""
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
    sent = []

    def device():
        for k in range(200):
            frame = b.pack_frame(0, [0.5 * k, 0, 0, 0, 0, 0.01 * k], k, 25.0)
            os.write(master, (b"\xAA\x01junk" if k % 50 == 7 else b"") + frame)
            sent.append(k)
            time.sleep(0.0005)
    thread = threading.Thread(target=device)
    thread.start()
    parser = b.FrameParser()
    deadline = time.monotonic() + 5.0
    while parser.timestamp_us < 199 and time.monotonic() < deadline:
        waiting = port.in_waiting
        if waiting:
            parser.feed(port.read(waiting))
        else:
            time.sleep(0.0005)
    thread.join()
    port.close()
    os.close(master)
    os.close(slave)
    assert parser.timestamp_us == 199 and parser.wrench[0] == pytest.approx(99.5)
    assert parser.frames >= 195                     # a frame after each garbage burst may go


@pytest.mark.parametrize("status, needle", [(b.STATUS_OVERRANGE, "over-range"),
                                            (b.STATUS_INVALID, "invalid measurements"),
                                            (b.STATUS_RAW, "raw gauge values"),
                                            (b.STATUS_TOO_LONG, "took too long"),
                                            (0, None)])
def test_status_bits_through_the_hal_device(status, needle):
    """The HAL device refuses frames whose status says the reading cannot be used
    (over-range: a saturated push; invalid; RAW gauge values, not newtons; the sensor's
    application took too long for the sample) and takes a frame with status 0."""
    from hal.errors import CorruptData
    from hal.serial_devices import SerialForceTorqueSensor

    class Clock:
        def now(self):
            return 1.0
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
    try:
        dev = SerialForceTorqueSensor(port, Clock(), 0.5)
        dev.configure()
        dev.activate()
        os.write(master, b.pack_frame(status, [1, 2, 3, 0, 0, 0], 7, 25.0))
        deadline = time.monotonic() + 2.0
        while port.in_waiting < b.FRAME and time.monotonic() < deadline:
            time.sleep(0.001)
        if needle is None:
            assert dev.read(1.0).force_n == [1.0, 2.0, 3.0]
        else:
            with pytest.raises(CorruptData, match=needle):
                dev.read(1.0)
    finally:
        port.close()
        os.close(master)
        os.close(slave)
