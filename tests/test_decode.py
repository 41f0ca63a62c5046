"""``casterbrake decode``: bus recordings (candump -L, BLF) to MCAP through the DBC, read back
with the mcap library."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from drivers import io_node_protocol as p
from tools.cli import main


def _frame(frame_id, pack, *args) -> str:
    out = bytearray(8)
    pack(out, *args)
    return f"{frame_id:03X}#{out.hex().upper()}"


def _candump(path, lines):
    path.write_text("".join(f"({1797400000 + k * 0.001:.6f}) can0 {line}\n"
                            for k, line in enumerate(lines)))


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        out = [(c.topic, json.loads(m.data)) for _, c, m in reader.iter_messages(
            log_time_order=True)]
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    return out, meta


def test_a_candump_log_decodes_through_the_dbc_with_its_error_frames(tmp_path, capsys):
    good = _frame(p.ENCODER_WHEELS_ID, p.pack_encoder, p.ENCODER_WHEELS_ID, 100, 65535, 7, 0)
    status = _frame(p.BRAKE_STATUS_ID, p.pack_status, 0.25, 1.5, 8, p.AMP_OPEN_COIL, 0,
                    p.NODE_ACTIVE)
    corrupt = good[:-2] + ("00" if not good.endswith("00") else "11")
    lines = [good, status, corrupt,
             "20000040#0000000000000000",                 # bus-off
             "20000204#0010000000000A80",                 # controller: RX passive, counters
             "7FF#", "12345678#AABB"]                      # unknown ids
    rec = tmp_path / "rec.log"
    _candump(rec, lines)
    assert main(["decode", str(rec)]) == 0
    assert "7 frames, 3 decoded" in capsys.readouterr().out
    messages, meta = _messages(tmp_path / "rec.log.mcap")
    wheels = [m for t, m in messages if t == "/can/ENCODER_WHEELS"]
    assert wheels[0]["wheel_count_0"] == 100 and wheels[0]["wheel_count_1"] == 65535
    assert wheels[0]["tick"] == 7 and wheels[0]["e2e_ok"] is True
    brake = [m for t, m in messages if t == "/can/BRAKE_STATUS"][0]
    assert brake["current_1"] == pytest.approx(1.5) and brake["fault_0"] == p.AMP_OPEN_COIL
    errors = [m for t, m in messages if t == "/can/errors"]
    assert "bus-off" in errors[0]["message"] and errors[0]["level"] == 4
    assert "RX error passive" in errors[1]["message"] and "rx errors 128" in errors[1]["message"]
    frames = [m for t, m in messages if t == "/can/frames"]
    assert len(frames) == 7 and frames[3]["error"] and frames[3]["id"] == 0x40
    assert frames[6]["extended"] and frames[6]["id"] == 0x12345678
    counts = meta["casterbrake.decode"]
    assert (counts["decoded"], counts["errors"], counts["unknown"], counts["crc_failures"]) == (
        "3", "2", "2", "1")
    # the corrupted frame is decoded but marked: its CRC fails as the driver's check does
    assert [m["e2e_ok"] for t, m in messages if t == "/can/ENCODER_WHEELS"] == [True, False]


def test_a_blf_recording_keeps_its_error_frame_class_bits(tmp_path):
    import can
    rec = tmp_path / "rec.blf"
    good = bytearray(8)
    p.pack_encoder(good, p.ENCODER_PIVOTS_ID, 5, 6, 9, 0)
    with can.BLFWriter(str(rec)) as w:
        w.on_message_received(can.Message(
            timestamp=1797400000.0, arbitration_id=p.ENCODER_PIVOTS_ID, is_extended_id=False,
            data=bytes(good), channel=0))
        w.on_message_received(can.Message(timestamp=1797400000.1, arbitration_id=0x20000040,
                                          is_extended_id=True, is_error_frame=True,
                                          data=bytes(8), channel=0))
    assert main(["decode", str(rec), "--out", str(tmp_path / "out.mcap")]) == 0
    messages, _ = _messages(tmp_path / "out.mcap")
    pivots = [m for t, m in messages if t == "/can/ENCODER_PIVOTS"]
    assert pivots[0]["pivot_count_1"] == 6 and pivots[0]["e2e_ok"] is True
    assert "bus-off" in [m for t, m in messages if t == "/can/errors"][0]["message"]


@pytest.mark.parametrize("content, args, text", [
    ("(1.000000) can0 120#01\nnot a frame\n", [], "rec.log:2: not a candump -L line"),
    ("(1.000000) can0 120#0\n", [], "rec.log:1: not a candump -L line"),
    ("", ["--dbc", "/etc/hostname"], "--dbc = '/etc/hostname': not a DBC file"),
])
def test_bad_recordings_are_named_and_leave_no_file(tmp_path, capsys, content, args, text):
    rec = tmp_path / "rec.log"
    rec.write_text(content)
    assert main(["decode", str(rec), *args]) == 2
    assert text in capsys.readouterr().err
    assert not (tmp_path / "rec.log.mcap").exists()


def test_decode_never_overwrites(tmp_path, capsys):
    rec = tmp_path / "rec.log"
    _candump(rec, ["7FF#"])
    out = tmp_path / "keep.mcap"
    out.write_text("precious")
    assert main(["decode", str(rec), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err and out.read_text() == "precious"
    assert main(["decode", str(tmp_path / "rec.xyz")]) == 2
