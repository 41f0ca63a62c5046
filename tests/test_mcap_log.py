"""The firmware's MCAP log, read back with the format's reference reader (``mcap``) and an
independent ROS 2 CDR decoder (``mcap-ros2-support``): the files our own writer makes must
be what those libraries (and so Foxglove) expect, byte for byte."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from firmware_py import log_channels as lc
from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware
from firmware_py.mcap_writer import McapWriter
from firmware_py.run_log import read_cycles
from firmware_py.telemetry import read_log
from hal.registry import create_io


def _run(tmp_path, seconds=1.0, **telemetry):
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": True, "folder": str(tmp_path / "log"),
                                           "robot_id": "r1", **telemetry}}, "test")
    io_ = create_io(config.scenario.backend, config.scenario.params,
                    config.scenario.backend_options)
    fw = Firmware(config, io_)
    try:
        fw.run(duration_s=seconds)
    finally:
        io_.shutdown()
    return fw


def test_the_writer_s_files_pass_the_reference_reader_with_crcs_checked():
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_bytes=300)
    w.start()
    schema = w.register_schema("foxglove.Log", "jsonschema", json.dumps(lc.LOG).encode())
    channel = w.register_channel("/events", "json", schema, {"k": "v"})
    times = [5, 3, 9, 1, 7] * 8                       # out of order within chunks
    for k, t in enumerate(times):
        w.add_message(channel, t, lc.log(t, lc.INFO, f"m{k}"))
    w.add_metadata("run", {"a": "1"})
    w.finish()
    buf.seek(0)
    reader = make_reader(buf, validate_crcs=True)
    summary = reader.get_summary()
    assert summary.statistics.message_count == len(times)
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 1
    assert (summary.statistics.message_start_time, summary.statistics.message_end_time) == (1, 9)
    got = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
    assert got == sorted(times)
    assert [m.metadata for m in reader.iter_metadata()] == [{"a": "1"}]
    assert summary.channels[channel].metadata == {"k": "v"}


def test_a_run_s_log_reads_back_through_the_reference_libraries(tmp_path):
    fw = _run(tmp_path)
    segments = sorted(fw.writer.folder.glob("casterbrake-*.mcap"))
    assert len(segments) == 1
    with open(segments[0], "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {lc.CYCLE_TOPIC, lc.TF_TOPIC, lc.POSE_TOPIC, lc.STATE_TOPIC,
                               lc.EVENTS_TOPIC}
        names = {summary.schemas[c.schema_id].name for c in topics.values()}
        assert {"foxglove.FrameTransform", "foxglove.PoseInFrame", "foxglove.Log"} <= names
        counts = summary.statistics.channel_message_counts
        assert counts[topics[lc.CYCLE_TOPIC].id] == fw.cycles
        # the pose at 50 Hz of a 1 kHz loop
        assert counts[topics[lc.TF_TOPIC].id] == pytest.approx(fw.cycles / 20, abs=3)
        schema = summary.schemas[topics[lc.CYCLE_TOPIC].schema_id].data.decode()
        assert "float64 x_m  # [m]" in schema and "float64 brake_torque_nm_1  # [N·m]" in schema
        decoded = [d for _, _, _, d in reader.iter_decoded_messages(topics=[lc.CYCLE_TOPIC])]
        f.seek(0)
        tf = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(
            topics=[lc.TF_TOPIC])]
        f.seek(0)
        events = [json.loads(m.data)["message"] for _, _, m in make_reader(f).iter_messages(
            topics=[lc.EVENTS_TOPIC])]
    columns, data, meta = read_log(fw.writer.folder)
    assert meta["robot_id"] == "r1" and data.shape == (fw.cycles, len(columns))
    # the independent decoder sees the same numbers, field by field
    for k in (0, len(decoded) // 2, len(decoded) - 1):
        for name in ("t_s", "x_m", "heading_rad", "brake_torque_nm_0", "current_a_1"):
            assert getattr(decoded[k], name) == data[k, columns.index(name)]
    # the transform is the estimated pose: yaw as a unit quaternion about z
    last = tf[-1]
    h = 2 * math.atan2(last["rotation"]["z"], last["rotation"]["w"])
    row = np.argmin(np.abs(data[:, columns.index("t_s")] - (
        last["timestamp"]["sec"] + last["timestamp"]["nsec"] * 1e-9
        - int(meta["epoch_offset_ns"]) * 1e-9)))
    assert h == pytest.approx(data[row, columns.index("heading_rad")], abs=1e-6)
    assert last["translation"]["x"] == pytest.approx(data[row, columns.index("x_m")])
    assert [e for e in events if "->" in e][:3] == [
        "BOOT -> SELFTEST: boot", events[1], "READY -> RUNNING: start"]
    assert events[-1].startswith("RUNNING -> STOPPED")


def test_a_log_cut_short_reads_up_to_its_last_whole_chunk(tmp_path):
    fw = _run(tmp_path, seconds=2.5)
    segment = next(fw.writer.folder.glob("casterbrake-*.mcap"))
    whole = segment.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[:len(whole) * 2 // 3])        # the power went: no summary, no end
    columns, units, data, meta = read_cycles(str(cut))
    full = read_cycles(str(segment))[2]
    assert "truncated" in meta and 0 < len(data) < len(full)
    assert (data == full[:len(data)]).all()             # what is there is right


def test_the_state_channel_follows_the_state_machine(tmp_path):
    fw = _run(tmp_path, seconds=1.5)
    segment = next(fw.writer.folder.glob("casterbrake-*.mcap"))
    with open(segment, "rb") as f:
        states = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(
            topics=[lc.STATE_TOPIC])]
    assert states[0]["state"] == "SELFTEST" and {s["robot_id"] for s in states} == {"r1"}
    assert all(s["fault"] is None for s in states)
    assert {s["state"] for s in states} >= {"SELFTEST", "READY", "RUNNING"}


def test_a_fault_is_on_the_state_channel_with_its_reason(tmp_path):
    from firmware_py.run_log import RunLog, write_mcap
    columns = ["t_s", "state", "mode", "x_m", "y_m", "heading_rad", "vx_m_s"]
    data = np.zeros((100, len(columns)))
    data[:, 0] = np.arange(100) * 1e-3
    data[:, 1] = 3
    data[60:, 1] = 4
    log = RunLog(columns, ["s", "", "", "m", "m", "rad", "m/s"], robot_id="x",
                 epoch_offset_ns=0, state_names={3: "RUNNING", 4: "FAULT"}, mode_names={})
    path = tmp_path / "f.mcap"
    write_mcap(str(path), log, data, [(0.0595, "RUNNING", "FAULT", "encoders: stale")])
    with open(path, "rb") as f:
        msgs = [(c.topic, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages(
            topics=[lc.STATE_TOPIC, lc.EVENTS_TOPIC], log_time_order=True)]
    faults = [m for t, m in msgs if t == lc.STATE_TOPIC and m["state"] == "FAULT"]
    assert faults and all(m["fault"] == "encoders: stale" for m in faults)
    assert [m["level"] for t, m in msgs if t == lc.EVENTS_TOPIC] == [lc.WARNING]
    with pytest.raises(ValueError, match="no column"):
        RunLog(["t_s"], [""], robot_id="x", epoch_offset_ns=0, state_names={}, mode_names={})
    with pytest.raises(ValueError, match="ROS 2 field name"):
        lc.cycle_schema(["Bad Name"], [""])


def test_the_shipped_foxglove_layout_is_what_the_builder_makes_and_names_our_channels():
    pytest.importorskip("foxglove")
    from tools.foxglove_layout import SHIPPED, build
    assert SHIPPED.read_text().strip() == build()
    layout = json.loads(build())
    text = json.dumps(layout)
    for path in ("/cycle.human_force_n", "/cycle.brake_torque_nm_1", "/state.state",
                 lc.EVENTS_TOPIC):
        assert path in text
    from firmware_py.telemetry import firmware_columns
    names = {c.name for c in firmware_columns(2)}
    plotted = {p["value"].split(".", 1)[1] for p in _plot_paths(layout)}
    assert plotted <= names, plotted - names


def _plot_paths(node):
    if isinstance(node, dict):
        if node.get("panelType") == "Plot":
            yield from node["config"]["paths"]
        for v in node.values():
            yield from _plot_paths(v)
    elif isinstance(node, list):
        for v in node:
            yield from _plot_paths(v)


def test_a_file_system_without_locks_still_gets_the_log(tmp_path, monkeypatch):
    """flock unsupported (NFS, CIFS): the run is logged all the same, the reason noted."""
    import errno
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")
    monkeypatch.setattr(fcntl, "flock", no_locks)
    fw = _run(tmp_path, seconds=0.5, writer="thread")
    assert fw.writer.written == fw.cycles and fw.writer.errors == 0
    assert "no lock" in fw.writer.last_error
    assert read_log(fw.writer.folder)[1].shape[0] == fw.cycles
