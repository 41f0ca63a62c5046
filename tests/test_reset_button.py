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


@pytest.mark.parametrize("robot, safety, needle", [
    ({"grip_switch": False}, {"software_reset": True}, "needs the grip switch"),
    ({"reset_button": False}, {"software_reset": False}, "no reset button"),
])
def test_a_reset_that_cannot_be_trusted_or_cannot_happen_is_refused(robot, safety, needle):
    table = dataclasses.replace(paper_robot(), **robot).to_table()
    with pytest.raises(ConfigError) as info:
        parse_firmware({"firmware": {"scenario": "path"}, "robot": table, "safety": safety},
                       "test")
    assert info.value.field == "safety.software_reset" and needle in str(info.value)
