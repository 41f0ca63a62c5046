"""A reset that needs a person (issue #23): on the robot SIGHUP or ``casterbrake reset``
only arm a reset, which the I/O node's reset button completes at its release (ISO 13849-1's
manual reset); ``[safety] software_reset`` is the bench's way, and the configuration says
which a robot may use."""

from __future__ import annotations

import dataclasses

import pytest

from control import paper_robot
from control.config import ConfigError
from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware, State
from hal.registry import create_io

FAULT = [[0.5, 0.6]]                 # an F/T dropout: its cause gone at 0.6 s


def _firmware(backend="sim", presses=(), software_reset=False):
    config = parse_firmware({
        "firmware": {"scenario": "path"}, "scenario": {"backend": backend},
        "safety": {"software_reset": software_reset},
        "sim": {"realtime": False, "faults": {"ft_dropout": FAULT},
                "person": {"reset_presses": [list(w) for w in presses]}},
        "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    return Firmware(config, io), io


def _run(fw, io, requests=(0.8,), duration_s=3.0):
    """Run, sending a reset request (SIGHUP) at each time of ``requests`` in FAULT; returns
    the states entered after the FAULT, and the robot's true travel from the FAULT on."""
    pending = list(requests)
    marks = {}

    def hook(f):
        t = f.clock.now()
        if f.state is State.FAULT:
            marks.setdefault("at", io.truth.distance_m)
        if pending and t >= pending[0]:
            pending.pop(0)
            f.request_reset()
    try:
        fw.run(duration_s=duration_s, on_cycle=hook)
    finally:
        io.shutdown()
    states = [(round(tr[0], 3), tr[2]) for tr in fw.transitions]
    k = next(i for i, s in enumerate(states) if s[1] == "FAULT")
    return states[k:], io.truth.distance_m - marks["at"]


@pytest.mark.parametrize("backend", ["sim", "can-sim"])
def test_a_request_arms_and_the_buttons_release_completes(backend):
    """SIGHUP at 0.8 s arms; the button pressed 1.0–1.1 s completes the reset at its
    release (on can-sim through ENCODER_PIVOTS' bit 6 and the real driver); the reset's
    self-test then runs its reset_clear_s."""
    fw, io = _firmware(backend, presses=[(1.0, 1.1)])
    states, _ = _run(fw, io)
    assert [s for _, s in states[:4]] == ["FAULT", "SELFTEST", "READY", "RUNNING"], states
    assert 1.1 <= states[1][0] <= 1.11, states        # at the release (a frame or two)


def test_a_request_alone_or_a_press_alone_clears_nothing():
    """Without the button the armed reset waits and then lapses; a press with no request
    (someone leaning on the button) clears nothing; the brakes hold all the while and the
    robot does not move."""
    fw, io = _firmware(presses=())
    states, moved = _run(fw, io)
    assert [s for _, s in states] == ["FAULT", "STOPPED"] and moved < 0.05
    fw, io = _firmware(presses=[(1.0, 1.1)])
    states, moved = _run(fw, io, requests=())
    assert [s for _, s in states] == ["FAULT", "STOPPED"] and moved < 0.05


def test_a_press_held_from_before_the_request_does_not_count():
    """The button held down 0.7–1.5 s across the request at 0.8 s: its release is not a
    press made for this reset. A second press, 2.0–2.1 s, completes it."""
    fw, io = _firmware(presses=[(0.7, 1.5)])
    states, _ = _run(fw, io)
    assert [s for _, s in states] == ["FAULT", "STOPPED"], states
    fw, io = _firmware(presses=[(0.7, 1.5), (2.0, 2.1)])
    states, _ = _run(fw, io, duration_s=3.5)
    assert states[1][1] == "SELFTEST" and 2.1 <= states[1][0] <= 2.11, states


def test_a_glitch_or_a_leaned_on_button_completes_nothing_and_requests_do_not_stack():
    """A 10 ms press (a glitch, a bounce) and a 6 s one (leaned on) complete nothing; more
    requests while armed neither spend the minute's resets nor lose a press in progress."""
    fw, io = _firmware(presses=[(1.0, 1.01)])
    states, _ = _run(fw, io)
    assert [s for _, s in states] == ["FAULT", "STOPPED"], states
    fw, io = _firmware(presses=[(1.0, 7.0)])
    states, _ = _run(fw, io, duration_s=8.0)
    assert [s for _, s in states] == ["FAULT", "STOPPED"], states
    fw, io = _firmware(presses=[(1.0, 1.2)])
    states, _ = _run(fw, io, requests=(0.8, 1.1, 1.15, 1.18))
    assert states[1][1] == "SELFTEST" and 1.2 <= states[1][0] <= 1.21, states
    assert len(fw._reset_times) == 1


def test_a_button_held_at_the_self_test_is_a_fault():
    """A reset button that reads pressed at rest (stuck, or wired inverted) fails the boot
    self-test: it would otherwise complete a reset on its first release."""
    fw, io = _firmware(presses=[(0.0, 30.0)])
    states, _ = _run(fw, io, requests=(), duration_s=0.5)
    assert fw.transitions[1][2] == "FAULT" and "reset_button: held down" in fw.fault_reason


def test_a_button_that_could_not_come_up_at_boot_is_set_up_for_the_reset():
    """A device failing its setup at boot leaves the FAULT before the reset button is set
    up; arming and a press still clear it, once the cause is gone."""
    fw, io = _firmware(presses=[(1.0, 1.1)])
    ft = io.ft_sensor
    original = ft._on_configure
    calls = []

    def flaky():
        calls.append(1)
        if len(calls) == 1:
            raise OSError("the sensor did not answer")
        original()
    ft._on_configure = flaky
    states, _ = _run(fw, io, duration_s=3.0)
    assert [s for _, s in states[:4]] == ["FAULT", "SELFTEST", "READY", "RUNNING"], states


def test_the_software_reset_is_the_simulators_default_and_hardware_needs_the_button():
    sim = parse_firmware({"firmware": {"scenario": "path"}}, "test")
    assert sim.safety.software_reset is True
    hw = parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can"},
                         "calibration": {"required": False}}, "test")
    assert hw.safety.software_reset is False
    # a bench's software reset on hardware is allowed, with the grip switch
    bench = parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can"},
                            "calibration": {"required": False},
                            "safety": {"software_reset": True}}, "test")
    assert bench.safety.software_reset is True


@pytest.mark.parametrize("backend, robot, safety, needle", [
    ("can", {"grip_switch": False}, {"software_reset": True}, "needs the grip switch"),
    ("can", {"reset_button": False}, {}, "no reset button"),            # the default: false
    ("sim", {"reset_button": False}, {"software_reset": False}, "no reset button"),
])
def test_a_reset_that_cannot_be_trusted_or_cannot_happen_is_refused(backend, robot, safety,
                                                                    needle):
    """On hardware a robot without a reset button does not quietly fall back to resets by
    signal (it must say software_reset = true, a bench's way, and have a grip switch)."""
    table = dataclasses.replace(paper_robot(), **robot).to_table()
    with pytest.raises(ConfigError) as info:
        parse_firmware({"firmware": {"scenario": "path"}, "robot": table, "safety": safety,
                        "scenario": {"backend": backend}, "calibration": {"required": False}},
                       "test")
    assert info.value.field == "safety.software_reset" and needle in str(info.value)
    # a simulated robot without a grip switch resets by request (no real person at risk)
    table = dataclasses.replace(paper_robot(), grip_switch=False).to_table()
    assert parse_firmware({"firmware": {"scenario": "path"}, "robot": table},
                          "test").safety.software_reset is True
