"""Bota serial F/T protocol: CRC, frames, sync search and resynchronisation after garbage,
CRC rejection, partial reads, and a stream over a real pty pair with pyserial."""

from __future__ import annotations

import math
import os
import select
import struct
import threading
import time

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from drivers import bota_serial as b
from waiting import wait_for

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
    # temperature compensation off, as Bota's example recommends
    assert cmds[0] == b"C" and cmds[1] == b"c,0,1,0,4"
    assert cmds[2] == b"f,256,0,0,1" and cmds[-1] == b"R"
    assert b.config_commands()[2] == b"f,51,0,0,1"                # about 1 kHz
    assert b.sample_period_s(51) == pytest.approx(0.000996, abs=1e-6)
    assert b.sample_period_s(512) == pytest.approx(0.01, abs=1e-4)  # about 100 Hz
    # three decimals, as the vendor's clients write them, and never over 64 characters
    assert b.offset_command([1, -2, 0, 0, 0, 0.5]) == b"b,-1.000,2.000,0.000,0.000,0.000,-0.500"
    assert len(b.offset_command([-999.999] * 6)) <= 64
    with pytest.raises(ValueError, match="64"):
        b.offset_command([123456.0] * 6)
    with pytest.raises(ValueError, match="baud"):
        b.config_commands(baud=12345)


def test_stream_over_a_pty_pair():
    """A simulated sensor writes frames (with some garbage) into the pty's master side; the
    host reads the slave side through pyserial, whatever has arrived each time, and parses
    them. The sensor writes as fast as the pty takes them (a full pty blocks its write until
    the host reads), so the host sees the stream in pieces, frames cut across reads."""
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)

    def device():
        for k in range(200):
            frame = b.pack_frame(0, [0.5 * k, 0, 0, 0, 0, 0.01 * k], k, 25.0)
            os.write(master, (b"\xAA\x01junk" if k % 50 == 7 else b"") + frame)
    thread = threading.Thread(target=device, daemon=True)
    thread.start()
    parser = b.FrameParser()
    deadline = time.monotonic() + 60.0            # for a machine busy on every core
    while parser.timestamp_us < 199 and time.monotonic() < deadline:
        select.select([port], [], [], 1.0)        # until bytes arrive, not for a time
        waiting = port.in_waiting
        if waiting:
            parser.feed(port.read(waiting))
    thread.join(60.0)
    port.close()
    os.close(master)
    os.close(slave)
    assert parser.timestamp_us == 199 and parser.wrench[0] == pytest.approx(99.5)
    # every frame, however the reads cut the stream; each garbage burst's 0xAA is one CRC
    # failure and its 6 bytes are skipped
    assert (parser.frames, parser.crc_errors, parser.skipped) == (200, 4, 24)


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
    dev, clock, master = _sensor_on_pty()
    try:
        _send(master, dev.port, b.pack_frame(status, [1, 2, 3, 0, 0, 0], 7, 25.0))
        if needle is None:
            assert dev.read(clock.t).force_n == [1.0, 2.0, 3.0]
        else:
            with pytest.raises(CorruptData, match=needle):
                dev.read(clock.t)
    finally:
        dev.port.close()
        os.close(master)


def test_the_age_limit_must_cover_two_sample_periods_of_the_filter():
    from control.config import ConfigError, Table
    from hal.serial_devices import read_device_options
    read_device_options(Table({"ft_sinc": 51, "ft_max_age_s": 0.02}, "hardware"), 0.5)
    with pytest.raises(ConfigError) as info:          # sinc 512: 10 ms a frame
        read_device_options(Table({"ft_sinc": 512, "ft_max_age_s": 0.015}, "hardware"), 0.5)
    assert info.value.field == "hardware.ft_max_age_s" and "20.0 ms" in str(info.value)


def test_the_port_is_opened_exclusively(tmp_path):
    """A second program cannot open the sensor's port (one `C` from it stops our stream)."""
    from hal.errors import BusError
    from hal.serial_devices import DeviceOptions, serial_ft_sensor
    master, slave = os.openpty()
    try:
        name = os.ttyname(slave)
        o = DeviceOptions(serial_port=name, serial_baud=460800, ft_protocol="bota", ft_sinc=51,
                          wheel_counts_per_rev=10000, pivot_counts_per_rev=10000,
                          encoder_max_age_s=0.02, ft_max_age_s=0.02, ft_max_force_n=1000.0,
                          ft_max_torque_nm=100.0, max_current_a=0.5, safe_current_a=0.5)
        first = serial_ft_sensor(o, clock=None)
        with pytest.raises(BusError, match="exclusively"):
            serial_ft_sensor(o, clock=None)
        first.port.close()
    finally:
        os.close(master)
        os.close(slave)


def _open_as_nobody(path: str) -> str:
    """Try to open ``path`` as uid 65534 in a child process: "opened", "EBUSY" or the
    error's name."""
    import errno
    pid = os.fork()
    if pid == 0:                                     # the child
        code = 3
        try:
            os.setgid(65534)
            os.setuid(65534)
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            os.close(fd)
            code = 0
        except OSError as exc:
            code = 1 if exc.errno == errno.EBUSY else 2
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    return {0: "opened", 1: "EBUSY"}.get(os.waitstatus_to_exitcode(status), "other")


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run a child as another user")
def test_the_tty_is_exclusive_for_the_kernel_too():
    """pyserial's exclusive=True is an advisory flock; TIOCEXCL makes the kernel refuse any
    other open of the tty (root's excepted): `echo C > /dev/ttyUSB0` fails with EBUSY."""
    from hal.serial_devices import exclusive_tty
    master, slave = os.openpty()
    try:
        name = os.ttyname(slave)
        os.chmod(name, 0o666)
        port = serial.Serial(name, baudrate=460800, timeout=0, exclusive=True)
        assert _open_as_nobody(name) == "opened"          # flock alone does not stop it
        assert exclusive_tty(port)
        assert _open_as_nobody(name) == "EBUSY"
        port.close()
    finally:
        os.close(master)
        os.close(slave)


def test_offsets_must_be_finite():
    with pytest.raises(ValueError, match="6 finite numbers"):
        b.offset_command([0.0, float("nan"), 0.0, 0.0, 0.0, 0.0])


def _step_clock(port):
    """A clock the test sets (the HAL device reads time only through it). Its sleeps wait
    for the sensor's next bytes on ``port`` (select: an event, not a time), then pass the
    simulated time: the set-up's timeouts count the sensor's answers, not the machine's
    speed. A line silent for a minute of real time passes every timeout at once (a sensor
    that does not answer is a DeviceTimeout, not a hang)."""
    from hal.interfaces import Clock

    class StepClock(Clock):
        t = 0.0

        def now(self) -> float:
            return self.t

        def sleep_until(self, deadline_s: float) -> None:
            answered, _, _ = select.select([port], [], [], 60.0)
            self.t = max(self.t, deadline_s) if answered else math.inf
    return StepClock()


def _sensor_on_pty():
    """A configured, active serial F/T device on a pty, its clock, the pty master."""
    from hal.serial_devices import SerialForceTorqueSensor
    from wire_devices import SensorResponder
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
    os.close(slave)
    responder = SensorResponder(master)           # answers the identity reset at configure
    responder.start()
    clock = _step_clock(port)
    dev = SerialForceTorqueSensor(port, clock, 0.005)
    dev.configure()
    clock.t = 0.0
    responder.stop.set()
    responder.join()
    dev.activate()
    return dev, clock, master


def _send(master, port, *frames):
    """Write ``frames`` on the sensor's side and wait until the host's side has them all."""
    data = b"".join(frames)
    os.write(master, data)
    wait_for(lambda: port.in_waiting >= len(data), timeout_s=60.0,
             what=f"{len(data)} bytes on the host's side of the pty")


def test_a_bad_frame_is_not_hidden_by_a_good_one_in_the_same_read():
    from hal.errors import CorruptData
    dev, clock, master = _sensor_on_pty()
    try:
        _send(master, dev.port, b.pack_frame(b.STATUS_INVALID, [1] * 6, 1000, 25.0),
              b.pack_frame(0, [2] * 6, 2000, 25.0))
        clock.t = 0.002
        with pytest.raises(CorruptData, match="invalid measurements"):
            dev.read(clock.t)
    finally:
        dev.port.close()
        os.close(master)


def test_a_frame_is_as_old_as_its_own_stamp_and_an_older_stamp_is_not_new():
    """Frames read late keep their age (the least delay seen maps the sensor's µs clock onto
    ours); a frame whose stamp goes back (a replay, a sensor restarted) is not new."""
    from hal.errors import StaleSample
    dev, clock, master = _sensor_on_pty()
    try:
        for k in range(3):                          # on time: 1 ms apart, read at once
            clock.t = 0.001 * k
            _send(master, dev.port, b.pack_frame(0, [k] * 6, 1000 * k, 25.0))
            assert dev.read(clock.t).new
        _send(master, dev.port, b.pack_frame(0, [7] * 6, 3000, 25.0))
        clock.t = 0.0045                            # read 1.5 ms late: still 1.5 ms old
        s = dev.read(clock.t)
        assert s.new and s.timestamp_s == pytest.approx(0.003, abs=1e-6)
        _send(master, dev.port, b.pack_frame(0, [8] * 6, 1500, 25.0))     # back in time
        clock.t = 0.005
        assert not dev.read(clock.t).new
        clock.t = 0.0085                            # nothing newer: stale after 5 ms
        with pytest.raises(StaleSample):
            dev.read(clock.t)
    finally:
        dev.port.close()
        os.close(master)
