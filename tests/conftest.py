"""Shared test configuration: hypothesis profiles, robot-layout strategies and the default
suite's wall-clock sleep budget."""

from __future__ import annotations

import math
import os
import sys
import threading
import time

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from control import RobotParameters

# "ci" is the default: 300 examples per property, derandomized so that CI runs the same
# examples every time (a red CI then means the code changed, not the dice). "explore" draws
# new random examples on every run and "deep" draws 5000: run them to hunt for new cases.
settings.register_profile(
    "ci", max_examples=300, deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "explore", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "deep", max_examples=5000, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def robot_layouts(draw, min_casters: int = 2, max_casters: int = 4) -> RobotParameters:
    """Random but physical robots: 2–4 casters anywhere, a rigid wheel clear of them."""
    n = draw(st.integers(min_casters, max_casters))
    pivots: list[tuple[float, float]] = []
    while len(pivots) < n:
        p = (draw(st.floats(-0.6, 0.6, **finite)), draw(st.floats(-0.6, 0.6, **finite)))
        if all(math.dist(p, q) > 0.05 for q in pivots):
            pivots.append(p)
        else:
            # shift deterministically so the strategy never stalls
            pivots.append((p[0] + 0.1 * (len(pivots) + 1), p[1] - 0.13 * (len(pivots) + 1)))
            if any(math.dist(pivots[-1], q) <= 0.05 for q in pivots[:-1]):
                pivots.pop()
                pivots.append((0.7 + 0.2 * len(pivots), 0.9))
    min_sep = min(math.dist(p, q) for k, p in enumerate(pivots) for q in pivots[:k])
    rigid = (draw(st.floats(-0.8, 0.8, **finite)), draw(st.floats(-0.3, 0.3, **finite)))
    if any(math.dist(rigid, p) < 0.05 for p in pivots):
        rigid = (rigid[0] + 1.5, rigid[1])
    tau_max = draw(st.floats(0.5, 5.0, **finite))
    return RobotParameters.from_table({
        "wheel_radius_m": draw(st.floats(0.02, 0.2, **finite)),
        # casters closer than 2s would collide (RobotParameters rejects them)
        "caster_offset_m": draw(st.floats(0.005, min(0.1, 0.45 * min_sep), **finite)),
        "caster_pivots_m": [list(p) for p in pivots],
        "rigid_wheel_m": list(rigid),
        "representative_distance_m": 0.3,
        "brake_max_torque_nm": tau_max,
        "brake_residual_torque_nm": draw(st.floats(0.0, 0.1, **finite)) * tau_max,
        "brake_rated_current_a": 0.5,
        "mass_kg": draw(st.floats(5.0, 200.0, **finite)),
        "inertia_kgm2": draw(st.floats(0.2, 50.0, **finite)),
        "damping_n_s_per_m": 1.0,
        "damping_n_m_s_per_rad": 1.0,
        "grip_switch": draw(st.booleans()),
        "reset_button": draw(st.booleans()),
        "imu": draw(st.booleans()),
        "imu_position_m": [draw(st.floats(-0.5, 0.5, **finite)), 0.0],
    })


angles = st.floats(-2 * math.pi, 2 * math.pi, **finite)


@st.composite
def near_singular_angles(draw, params) -> list[float]:
    """Pivot angles at or near the singular set: every force-map column nearly parallel to a
    random direction d (col_i ∝ (cos φ, m_x sin φ − m_y cos φ) ∥ d ⇔
    tan φ = (d_1 + d_0 m_y)/(d_0 m_x)), each perturbed by 0 or up to 1e-3 rad."""
    d_angle = draw(st.floats(-math.pi, math.pi, **finite))
    d0, d1 = math.cos(d_angle), math.sin(d_angle)
    wx, wy = params.rigid_wheel_m
    out = []
    for cx, cy in params.caster_pivots_m:
        phi = math.atan2(d1 + d0 * (cy - wy), d0 * (cx - wx))
        phi += draw(st.sampled_from([0.0, math.pi]))
        phi += draw(st.sampled_from([0.0, 1e-12, -1e-9, 1e-6, -1e-4, 1e-3]))
        out.append(phi)
    return out


# ---------------------------------------------------------------- the wall-clock sleep budget
# A default-suite test may sleep on the wall clock for at most SLEEP_BUDGET_S in total: a fixed
# sleep is a bet on the machine's speed (too short under load, wasted when idle). What counts
# is every time.sleep called from a test file, on any thread (a fake device's pacing too),
# and the real-time clock's sleeps in the test's process (below); waiting for an event
# (tests/waiting.py, a socket or queue timeout) does not. Tests marked `realtime` are
# exempt: they run only in `make test-realtime`. Each test's total is written to the JUnit
# report as the property wall_sleep_s (benchmarks/flake_check.py reports it).
SLEEP_BUDGET_S = 0.2
_TESTS_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep
_EXEMPT = {os.path.join(_TESTS_DIR, "waiting.py")}
_real_sleep = time.sleep


class _SleepMeter:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.total_s = 0.0
        self.sites: dict[str, float] = {}

    def reset(self) -> None:
        with self.lock:
            self.total_s = 0.0
            self.sites = {}

    def add(self, seconds: float, site: str) -> None:
        with self.lock:
            self.total_s += seconds
            self.sites[site] = self.sites.get(site, 0.0) + seconds


_meter = _SleepMeter()


def _metered_sleep(seconds: float) -> None:
    code = sys._getframe(1).f_code
    if code.co_filename.startswith(_TESTS_DIR) and code.co_filename not in _EXEMPT:
        try:
            counted = max(0.0, float(seconds))
        except (TypeError, ValueError):
            counted = 0.0
        _meter.add(counted, f"{os.path.basename(code.co_filename)}:{code.co_name}")
    _real_sleep(seconds)


# … and every sleep of the real-time clock (hal.clock.MonotonicClock) in the test's process,
# whoever calls it: a firmware loop on the host's clock in a default-suite test (the pattern
# of issue #21) is a real-time run, and its sleeps count against the budget
from hal.clock import MonotonicClock  # noqa: E402

_real_sleep_until = MonotonicClock.sleep_until


def _metered_sleep_until(self: MonotonicClock, deadline_s: float) -> None:
    ahead = deadline_s - self.now()
    if ahead > 0.0:
        _meter.add(ahead, "hal.clock.MonotonicClock.sleep_until (a real-time loop)")
    _real_sleep_until(self, deadline_s)


def pytest_configure(config: pytest.Config) -> None:
    time.sleep = _metered_sleep
    MonotonicClock.sleep_until = _metered_sleep_until  # type: ignore[method-assign]


def pytest_unconfigure(config: pytest.Config) -> None:
    time.sleep = _real_sleep
    MonotonicClock.sleep_until = _real_sleep_until  # type: ignore[method-assign]


@pytest.fixture(autouse=True)
def _wall_clock_sleep_budget(request: pytest.FixtureRequest):
    _meter.reset()
    yield
    total, sites = _meter.total_s, dict(_meter.sites)
    request.node.user_properties.append(("wall_sleep_s", round(total, 4)))
    if total > SLEEP_BUDGET_S and request.node.get_closest_marker("realtime") is None:
        worst = ", ".join(f"{k} {v:.3f} s" for k, v in sorted(sites.items(),
                                                              key=lambda kv: -kv[1])[:3])
        pytest.fail(f"this test slept {total:.3f} s on the wall clock (budget "
                    f"{SLEEP_BUDGET_S} s: wait for the event instead, tests/waiting.py): {worst}",
                    pytrace=False)


# The log process (firmware_py/log_process.py) and the writer thread are supervised on the
# host's clock with the robot's bounds: a child silent for 3 s while fed is killed as hung,
# one not finished 3.5 s after the stop is killed, a writer thread gets 5 s to close its
# segment. On a machine busy on every core a child at nice 10 can miss those without being
# broken, and a test that expects every record on disk would then fail by the machine's
# load. The default suite therefore gives them CHILD_TIMEOUT_S: only a broken child reaches
# it. Tests of the bounds themselves set their own (tests/test_live_stream.py moves a
# ManualClock by hand); `realtime` tests keep the robot's.
CHILD_TIMEOUT_S = 120.0


@pytest.fixture(autouse=True)
def _patient_log_supervision(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch):
    if request.node.get_closest_marker("realtime") is None:
        from firmware_py import log_process, telemetry
        monkeypatch.setattr(log_process, "HANG_S", CHILD_TIMEOUT_S)
        monkeypatch.setattr(log_process, "FINISH_S", CHILD_TIMEOUT_S)
        monkeypatch.setattr(telemetry, "STOP_TIMEOUT_S", CHILD_TIMEOUT_S)
    yield
