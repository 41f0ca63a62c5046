"""Bota Systems serial 6-axis F/T sensor protocol (SensONE / Rokubi), over pyserial.

Frame (hardware-facts.md §2): ``0xAA`` + 34-byte little-endian payload + CRC-16 (LE)::

    u16 status @0 · 6 × f32 Fx Fy Fz Mx My Mz @2 · u32 timestamp (µs) @26 · f32 temperature @30

CRC-16/X-25 (poly 0x1021 reflected, init 0xFFFF, xorout 0xFFFF) over the 34 payload bytes.
Synchronisation: find 0xAA, check the CRC; on a mismatch skip one byte and search again
(garbage on the line costs frames, never a wrong sample). Status bits: b0 app took too long,
b1 over-range, b2 invalid measurements, b3 raw measurements.

Configuration is ASCII, each command answered by a line ``r,<status>,<letter>,<code>``
(status 0: done): ``C`` enters configuration mode and stops the stream (``r,0,C,0``);
``c,<tempcomp>,<calib>,<0 binary>,<baud code>``; ``f,<sinc>,<chop>,<fast>,<fir_off>``;
``b,<fx>,…,<mz>`` sensor offsets (the negated bias); ``s`` save; ``R`` run. Commands go out
bare, with no terminator, as Bota's own clients send them (bota_driver's
``RokubiminiSerialImpl::writeSerial``, the Python and MATLAB examples), at most 64
characters; the sensor knows a command is complete from its form (:func:`complete_command`,
what the simulated sensor uses), and the host sends the next only after the answer.

Identity: after a software reset (``I``) the sensor boots again and prints ``App Init`` and
the lines ``name: <product>``, ``S/N: <decimal>`` and ``FW version: <text>``, each ended by
``\r`` — the lines bota_driver's ``parseCommunicationMsgs`` reads after its reset. The host
reads them before configuring (:func:`parse_identity`) and the calibration file records the
serial number and firmware its F/T bias was measured on.

Only the protocol lives here. What the HAL's serial F/T device needs of a protocol module
(``hal/serial_devices.py``, ``FT_PROTOCOLS``): ``NAME``, ``BAUD_CODES``, a ``FrameParser()``
with ``feed(bytes) -> frames completed``, ``wrench`` (6 floats), ``status``, ``frames``,
``crc_errors``, ``skipped``; ``status_problem(status) -> str | None``;
``setup_commands(sinc, baud) -> list[bytes]``; and for the answers to them
``ACK_TIMEOUT_S``, ``ack_letter(command)``, ``find_ack(buffer, letter)``. Another sensor
(Robotiq FT 300, Leptrino) is one more module with these names and one more entry there.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Iterable, Sequence

# bytes as read from the port, or the parser's buffer
Data = bytes | bytearray

HEADER = 0xAA
PAYLOAD = 34
FRAME = 1 + PAYLOAD + 2
_PAYLOAD = struct.Struct("<H6fIf")
_CRC = struct.Struct("<H")

STATUS_TOO_LONG = 1
STATUS_OVERRANGE = 2
STATUS_INVALID = 4
STATUS_RAW = 8

BAUD_CODES = {9600: 0, 57600: 1, 115200: 2, 230400: 3, 460800: 4}


def crc16_x25(data: Data, start: int = 0, length: int | None = None) -> int:
    crc = 0xFFFF
    end = len(data) if length is None else start + length
    for k in range(start, end):
        crc ^= data[k]
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc ^ 0xFFFF


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_TABLE = _crc_table()


def crc16_fast(data: Data, start: int, length: int) -> int:
    """Table-driven CRC-16/X-25 (the parser's hot path)."""
    crc = 0xFFFF
    table = _TABLE
    for k in range(start, start + length):
        crc = (crc >> 8) ^ table[(crc ^ data[k]) & 0xFF]
    return crc ^ 0xFFFF


def pack_frame(status: int, wrench: Sequence[float], timestamp_us: int,
               temperature_c: float) -> bytes:
    payload = _PAYLOAD.pack(status & 0xFFFF, *wrench, timestamp_us & 0xFFFFFFFF, temperature_c)
    return bytes([HEADER]) + payload + _CRC.pack(crc16_fast(payload, 0, PAYLOAD))


class FrameParser:
    """Incremental parser: :meth:`feed` bytes as they come, read the newest good frame.

    ``frames`` counts good frames, ``crc_errors`` frames whose CRC failed, ``skipped`` bytes
    dropped while searching for a header.
    """

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.skipped = 0
        self.status = 0
        self.status_seen = 0          # OR of every good frame's status until the reader clears it
        self.wrench = [0.0] * 6
        self.timestamp_us = 0
        self.temperature_c = 0.0

    def feed(self, data: bytes) -> int:
        """Add bytes; returns how many good frames they completed."""
        buf = self.buffer
        buf += data
        good = 0
        start = 0
        n = len(buf)
        while n - start >= FRAME:
            if buf[start] != HEADER:
                nxt = buf.find(HEADER, start + 1)
                if nxt < 0:
                    self.skipped += n - start
                    start = n
                    break
                self.skipped += nxt - start
                start = nxt
                continue
            crc = buf[start + 1 + PAYLOAD] | (buf[start + 2 + PAYLOAD] << 8)
            if crc16_fast(buf, start + 1, PAYLOAD) != crc:
                self.crc_errors += 1
                self.skipped += 1
                start += 1             # resynchronise: the 0xAA was data, or the frame is bad
                continue
            values = _PAYLOAD.unpack_from(buf, start + 1)
            self.status = values[0]
            self.status_seen |= values[0]
            w = self.wrench
            for k in range(6):
                w[k] = values[1 + k]
            self.timestamp_us = values[7]
            self.temperature_c = values[8]
            self.frames += 1
            good += 1
            start += FRAME
        if start:
            del buf[:start]
        return good


SINC_PERIOD_S = 19.53125e-6      # the sample period is the sinc filter length × this
COMMAND_MAX_CHARS = 64            # the vendor's clients never send a longer command
# sinc 51 streams at about 1 kHz (0.996 ms), the control loop's rate
LOOP_SINC = 51


def sample_period_s(sinc: int) -> float:
    """Seconds between frames at a sinc filter length (512 → about 100 Hz, 51 → 1 kHz)."""
    return sinc * SINC_PERIOD_S


def config_commands(sinc: int = LOOP_SINC, baud: int = 460800,
                    temperature_compensation: bool = False,
                    calibration: bool = True) -> list[bytes]:
    """The ASCII commands that set a sensor up for binary streaming. Temperature
    compensation is off by default: Bota's example calls "0: disabled" the recommended
    setting."""
    if baud not in BAUD_CODES:
        raise ValueError(f"baud {baud} not one of {sorted(BAUD_CODES)}")
    setup = f"c,{int(temperature_compensation)},{int(calibration)},0,{BAUD_CODES[baud]}"
    return [b"C", setup.encode(), f"f,{sinc},0,0,1".encode(), b"R"]


def offset_command(bias: Iterable[float]) -> bytes:
    """``b,…``: the sensor subtracts these offsets (the negated bias) from now on, three
    decimals as the vendor's clients write them; a command longer than the 64 characters
    they send at most is refused (``ValueError``)."""
    values = list(bias)
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"offsets must be 6 finite numbers, not {values}")
    command = ("b," + ",".join(f"{-v:.3f}" for v in values)).encode()
    if len(command) > COMMAND_MAX_CHARS:
        raise ValueError(f"offset command of {len(command)} characters (at most "
                         f"{COMMAND_MAX_CHARS}): {command.decode()}")
    return command


NAME = "bota"


def status_problem(status: int) -> str | None:
    """Why a frame with these status bits must not be used, or None. Over-range is refused
    like invalid: a saturated reading under-reports the push (a person leaning hard). A RAW
    frame carries strain-gauge values, not newtons; "took too long" means the sensor's
    application missed its sample period (the frame is late or incomplete)."""
    if status & STATUS_INVALID:
        return f"sensor reports invalid measurements (status 0x{status:04x})"
    if status & STATUS_OVERRANGE:
        return f"sensor over-range (status 0x{status:04x}): the push exceeds its range"
    if status & STATUS_RAW:
        return f"sensor sends raw gauge values, not forces (status 0x{status:04x})"
    if status & STATUS_TOO_LONG:
        return f"sensor took too long for its sample (status 0x{status:04x})"
    return None


def setup_commands(sinc: int, baud: int) -> list[bytes]:
    return config_commands(sinc=sinc, baud=baud)


ACK_TIMEOUT_S = 0.5
RESET_COMMAND = b"I"
IDENTITY_TIMEOUT_S = 2.0
_IDENTITY = (re.compile(rb"name:\s([^\r]*)\r"), re.compile(rb"S/N:\s(\d+)\r"),
             re.compile(rb"FW version:\s(\S+)[^\r]*\r"))
_COMMANDS = re.compile(rb"[CRsIlw#]|c(,\d){4}|f,\d{1,4}(,\d){3}|b(,-?\d+\.\d{3}){6}")


def parse_identity(buffer: Data) -> tuple[str, str, str] | None:
    """(product name, serial number, firmware version) from the sensor's boot text, or
    None until all three lines have come."""
    found = []
    for pattern in _IDENTITY:
        m = pattern.search(buffer)
        if m is None:
            return None
        found.append(m.group(1).decode("ascii", "replace").strip())
    return found[0], found[1], found[2]


def identity_text(name: str, serial_number: int, firmware: str) -> bytes:
    """What the sensor prints after a reset (for the simulated device)."""
    return (f"App Init\r\nname: {name}\r\nS/N: {serial_number}\r\n"
            f"FW version: {firmware}\r\n").encode()


def complete_command(buffer: bytes) -> tuple[bytes, bytes] | None:
    """The sensor's side: (command, rest) if ``buffer`` starts with a complete command, or
    None while it is still arriving. A buffer that cannot become a command is dropped up to
    its next letter (``(b"", rest)``). Numbers are the vendor clients' fixed forms: one digit
    for flags and the baud code, three decimals for offsets."""
    m = _COMMANDS.match(buffer)
    if m is not None:
        return buffer[:m.end()], buffer[m.end():]
    if re.fullmatch(rb"(c(,\d?){0,4}|f(,\d{0,4})?(,\d?){0,3}|b(,-?\d*\.?\d{0,3}){0,6})",
                    buffer):
        return None                      # a prefix of a command: wait for the rest
    for k in range(1, len(buffer)):
        if chr(buffer[k]) in "CRsIlw#cfb":
            return b"", buffer[k:]
    return b"", b""
_ACK = re.compile(rb"r,(\d+),([A-Za-z]),(\d+)")


def ack_letter(command: bytes) -> str:
    """The letter the sensor's answer to ``command`` names (``r,<status>,<letter>,<code>``)."""
    return chr(command[0])


def find_ack(buffer: bytes, letter: str) -> tuple[int, int] | None:
    """(status, code) of the sensor's answer to the command ``letter`` in what arrived, or
    None if it has not come yet (binary frames may surround it)."""
    for m in _ACK.finditer(buffer):
        if m.group(2).decode() == letter:
            return int(m.group(1)), int(m.group(3))
    return None


def ack_line(letter: str, status: int = 0, code: int = 0) -> bytes:
    """What the sensor sends back (for the simulated device)."""
    return f"r,{status},{letter},{code}\r\n".encode()
