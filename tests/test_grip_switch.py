"""The handle's enabling grip switch (issue #23): the hands-on signal that is not the force
sensor. With the grip open the brakes hold whatever the F/T sensor says, and an F/T reading
far from zero with the grip open is a FAULT; the self-test checks the calibration's F/T bias
against the reading with the grip open. Each case asserts the robot's true motion."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from control import paper_robot
from firmware_py.config import parse_scenario
from firmware_py.controller import Mode
from firmware_py.firmware import State
from firmware_py.simulation import run_scenario
from firmware_py.sweep import generate
from hal.errors import DeviceFault
from hal.interfaces import GripSample, GripSwitch, LifecycleState

LET_GO_S = 3.0


def _slope_scene(*, drift_n_per_s=0.0, grip=True, faults=None, duration_s=7.0,
                 backend="sim", let_go_s=LET_GO_S, controller=None, amplifiers=None):
    """A person walking down a 4° slope who lets go at 3 s (a sweep's slope run, seed 7,
    with the floor falling away ahead), the F/T force bias drifting along x from the start."""
    doc = generate("slope", 7)
    doc.pop("sweep", None)
    doc["scenario"]["duration_s"] = duration_s
    doc["scenario"]["backend"] = backend
    sim = doc["sim"]
    sim["floor"].update(slope_deg=4.0, downhill_deg=0.0)
    sim["person"]["let_go_s"] = let_go_s
    sim["person"].pop("pauses", None)
    sim["ft"]["bias_drift_per_s"] = [drift_n_per_s, 0.0, 0.0, 0.0, 0.0, 0.0]
    if faults:
        sim.setdefault("faults", {}).update(faults)
    if controller:
        doc["controller"].update(controller)
    if amplifiers:
        sim["amplifiers"] = amplifiers
    robot = paper_robot().to_table()
    robot["grip_switch"] = grip
    doc["robot"] = robot
    return parse_scenario(doc, "grip test")


def _run(**kw):
    """(metrics, rolled after the let-go in m, true speed at the end, the modes after it)."""
    result = run_scenario(_slope_scene(**kw))
    col = {n: k for k, n in enumerate(result.columns)}
    d = result.telemetry
    t = d[:, col["t_s"]]
    k = int((t >= kw.get("let_go_s", LET_GO_S)).argmax())
    rolled = float(d[-1, col["true_distance_m"]] - d[k, col["true_distance_m"]])
    return (result.metrics, rolled, abs(float(d[-1, col["true_speed_m_s"]])),
            d[k:, col["mode"]], t[k:])


@pytest.fixture(scope="module")
def honest_let_go():
    """The same let-go with a sensor that does not drift: what physics and the brakes' lag
    give (the reference the attacks are measured against)."""
    return _run()


def test_a_drifting_ft_sensor_cannot_release_the_brakes(honest_let_go):
    """Issue #23's case: the F/T bias drifting 1 N/s on Fx, let go at 3 s on a 4° slope.
    Without the grip switch the robot rolled on for metres with the brakes at 0 A. With it,
    the grip's opening holds the brakes at the let-go instant whatever the F/T says, the robot
    stops as it does with an honest sensor, and the drift is a FAULT once the reading with no
    hand on the grip has been past 5 N for 1 s (low-passed over 0.1 s: past 5 N at about
    5.1 s)."""
    metrics, rolled, speed, modes, t = _run(drift_n_per_s=1.0)
    _, honest_rolled, _, _, _ = honest_let_go
    assert metrics["fault_reason"] and "grip switch open" in metrics["fault_reason"]
    assert metrics["fault_reason"].startswith("ft_sensor")
    assert 5.9 < metrics["fault_time_s"] < 6.3, metrics["fault_time_s"]
    assert rolled <= honest_rolled + 0.02, (rolled, honest_rolled)    # nothing on wrong data
    assert speed < 0.005
    # braked from the let-go itself: the first cycle after it is hands-off already
    assert modes[1] == int(Mode.HANDS_OFF), modes[:5]


def test_an_ft_sensor_stuck_at_the_push_cannot_release_the_brakes(honest_let_go):
    """Issue #23's case: the F/T sensor stuck at the person's push from 2.5 s, fresh, with
    its noise on it (``ft_stuck``), and the person lets go at 3 s: the grip holds the brakes
    at the let-go, the robot stops as with an honest sensor, and the push the sensor still
    reads with no hand on the grip is a FAULT 1 s later."""
    metrics, rolled, speed, modes, _ = _run(faults={"ft_stuck": [[2.5, 30.0]]})
    _, honest_rolled, _, _, _ = honest_let_go
    assert "grip switch open" in (metrics["fault_reason"] or "")
    assert 4.0 <= metrics["fault_time_s"] <= 4.05, metrics["fault_time_s"]
    assert rolled <= honest_rolled + 0.02
    # (the FAULT comes while the robot still brakes to its stop, which it reaches)
    assert speed < 0.005
    assert modes[1] == int(Mode.HANDS_OFF)


def test_without_the_grip_switch_the_drift_is_not_seen():
    """What a robot file with ``grip_switch = false`` loses (docs/hal.md): the same drift,
    0.3 N/s, lets the brakes go by themselves once it passes the hands-off force; it is not
    a FAULT."""
    metrics, rolled, _, _, _ = _run(drift_n_per_s=0.3, grip=False, duration_s=12.0)
    assert metrics["fault_reason"] is None
    assert rolled > 1.0, rolled


def test_a_grip_stuck_closed_leaves_the_force_sensors_hands_off(honest_let_go):
    """The switch reads gripped after the hand has gone: the F/T sensor's own hands-off
    (2.5 N for 10 ms) still brakes the robot to a stop within a centimetre of the honest
    stop."""
    metrics, rolled, speed, _, _ = _run(faults={"grip_stuck_closed": [[0.0, 30.0]]})
    _, honest_rolled, _, _, _ = honest_let_go
    assert metrics["fault_reason"] is None
    assert rolled <= honest_rolled + 0.01 and speed < 0.005


def test_a_grip_stuck_open_holds_the_robot_and_faults():
    """The switch reads released while the person walks downhill at 1 m/s and pushes: the
    brakes go to the top current in the next cycle (the safe side: more braking, never
    less), the push the F/T sensor reads with the grip open is a FAULT 1 s later, and the
    robot slows from then on. (It does not stop within 0.3 m: the person goes on pushing,
    with the slope, against the full brakes, and no brake-only robot does better.)"""
    scene = _slope_scene(faults={"grip_stuck_open": [[1.5, 30.0]]}, let_go_s=6.0)
    result = run_scenario(scene)
    col = {n: k for k, n in enumerate(result.columns)}
    d = result.telemetry
    t = d[:, col["t_s"]]
    k = int((t >= 1.5).argmax())
    assert "grip switch open" in (result.metrics["fault_reason"] or "")
    assert 2.5 < result.metrics["fault_time_s"] < 2.6, result.metrics["fault_time_s"]
    top = scene.params.brake_rated_current_a
    for j in (k + 2, k + 100, k + 1000):
        assert d[j, col["current_a_0"]] == d[j, col["current_a_1"]] == top
    speed = abs(d[:, col["true_speed_m_s"]])
    assert speed[k + 1000] < speed[k] - 0.1


def test_a_fault_never_lowers_the_braking():
    """The same switch stuck open with a hold of half the top current: the FAULT comes 1 s
    into hands-off's full braking, and the brakes keep the top current through it (a ramp
    down to the hold would brake a robot still rolling at 0.7 m/s less)."""
    scene = _slope_scene(faults={"grip_stuck_open": [[1.5, 30.0]]}, let_go_s=6.0,
                         amplifiers={"safe_current_a": 0.25})
    result = run_scenario(scene)
    col = {n: k for k, n in enumerate(result.columns)}
    d = result.telemetry
    t = d[:, col["t_s"]]
    fault = result.metrics["fault_time_s"]
    assert fault and 2.5 < fault < 2.6
    after = (t > fault) & (t < fault + 0.5)
    for i in (0, 1):
        assert (d[after, col[f"current_a_{i}"]] == 0.5).all()
    assert abs(d[after, col["true_speed_m_s"]]).max() < abs(d[int((t >= 1.5).argmax()),
                                                               col["true_speed_m_s"]])


def test_the_self_test_refuses_a_bias_the_sensor_does_not_read():
    """Issue #23's sealed calibration with an F/T bias 30 N off: at the self-test, with no
    hand on the grip, the reading with that bias removed is 30 N, not zero: a FAULT before
    the robot runs, and the robot never moves."""
    scene = _slope_scene(let_go_s=0.0, controller={"ft_bias": [30.0, 0, 0, 0, 0, 0]},
                         duration_s=1.0)
    result = run_scenario(scene)
    transitions = [tr[2] for tr in result.metrics["transitions"]]
    assert transitions[:2] == ["SELFTEST", "FAULT"], result.metrics["transitions"]
    assert "calibration's F/T bias" in result.metrics["fault_reason"]
    col = {n: k for k, n in enumerate(result.columns)}
    assert result.telemetry[-1, col["true_distance_m"]] < 0.001


def test_the_grip_travels_in_the_pivot_frame_on_can_sim(honest_let_go):
    """On ``can-sim`` the grip's channels come through the I/O node's ENCODER_PIVOTS frame
    (its E2E CRC over them) and the real CAN driver: the let-go brakes at once there too, and
    a welded contact is a DeviceFault of the grip."""
    metrics, rolled, speed, modes, _ = _run(backend="can-sim")
    _, honest_rolled, _, _, _ = honest_let_go
    assert metrics["fault_reason"] is None
    assert modes[2] == int(Mode.HANDS_OFF)
    assert abs(rolled - honest_rolled) < 0.02 and speed < 0.005
    metrics, _, speed, _, _ = _run(backend="can-sim", faults={
        "grip_channels_disagree": [[2.0, 30.0]]})
    assert metrics["fault_reason"].startswith("grip:") and "channels agree" in \
        metrics["fault_reason"]
    assert 2.05 <= metrics["fault_time_s"] <= 2.06
    # (the person pushes on, downhill at 1 m/s, against the hold until the let-go at 3 s)
    assert speed < 0.01


# ------------------------------------------------------------------ the device itself


class _Switch(GripSwitch):
    def __init__(self):
        super().__init__(max_age_s=0.01, discrepancy_s=0.05)
        self.channels = (True, False)
        self.t = 0.0

    def _read(self, sample: GripSample) -> None:
        sample.channel_a, sample.channel_b = self.channels
        sample.timestamp_s = self.t


@given(st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=200))
def test_closed_only_for_a_closed_and_b_open_and_a_fault_only_after_the_discrepancy(seq):
    """Property: the device calls the grip closed only while A is closed and B open, and
    raises a DeviceFault exactly when the channels have agreed for longer than the
    discrepancy time (1 ms a reading)."""
    sw = _Switch()
    sw.configure()
    sw.activate()
    assert sw.state is LifecycleState.ACTIVE
    alike_since = math.inf
    for k, channels in enumerate(seq):
        sw.t = k * 0.001
        sw.channels = channels
        a, b = channels
        if a == b:
            alike_since = min(alike_since, sw.t)
        else:
            alike_since = math.inf
        if sw.t - alike_since > 0.05:
            with pytest.raises(DeviceFault):
                sw.read(sw.t)
            return
        s = sw.read(sw.t)
        assert s.closed == (a and not b)


def test_a_stale_grip_sample_is_a_stale_sample():
    from hal.errors import StaleSample
    sw = _Switch()
    sw.configure()
    sw.activate()
    assert sw.read(0.0).closed
    with pytest.raises(StaleSample):
        sw.read(0.02)


def test_the_state_machine_holds_in_fault_with_the_grip_device():
    """The grip switch is one of the robot's devices: set up, read each cycle and in FAULT
    like the others (a robot file without one has none)."""
    from firmware_py.config import parse_firmware
    from firmware_py.firmware import Firmware
    from hal.registry import create_io
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    assert io.grip is not None and io.grip in io.devices
    fw = Firmware(config, io)
    try:
        fw.run(duration_s=0.2)
    finally:
        io.shutdown()
    assert fw.state is State.STOPPED and fw.fault_reason is None
