"""Counter and PWM sysfs drivers against a fake sysfs tree, including missing files and
permission errors."""

from __future__ import annotations

import math
import os

import pytest

from drivers.linux_sysfs import SysfsCounter, SysfsError, SysfsPwm


def _counter_tree(root, count="0"):
    folder = root / "counter0" / "count0"
    folder.mkdir(parents=True)
    (folder / "function_available").write_text(
        "increase\ndecrease\npulse-direction\nquadrature x4\n")
    for name in ("function", "ceiling", "enable"):
        (folder / name).write_text("")
    (folder / "count").write_text(count + "\n")
    return folder


def test_counter_setup_and_read(tmp_path):
    folder = _counter_tree(tmp_path, "4294967290")
    c = SysfsCounter(root=tmp_path)
    c.setup()
    assert (folder / "function").read_text() == "quadrature x4"
    assert (folder / "ceiling").read_text() == "4294967295"
    assert (folder / "enable").read_text() == "1"
    assert c.read() == 4294967290
    (folder / "count").write_text("12\n")                 # wrapped: the caller unwraps
    assert c.read() == 12
    c.close()


def test_counter_errors_name_the_path(tmp_path):
    with pytest.raises(SysfsError) as info:
        SysfsCounter(root=tmp_path).read()
    assert info.value.kind == "missing" and "count0/count" in info.value.path
    folder = _counter_tree(tmp_path)
    (folder / "function_available").write_text("increase\n")
    with pytest.raises(SysfsError, match="'quadrature x4' not offered"):
        SysfsCounter(root=tmp_path).setup()
    (folder / "count").write_text("garbage")
    with pytest.raises(SysfsError) as info:
        SysfsCounter(root=tmp_path).read()
    assert info.value.kind == "corrupt"


def test_permission_errors(tmp_path, monkeypatch):
    _counter_tree(tmp_path)
    real_open = os.open

    def denied(path, flags, *args):
        if str(path).endswith("count"):
            raise PermissionError(13, "Permission denied")
        return real_open(path, flags, *args)
    monkeypatch.setattr(os, "open", denied)
    with pytest.raises(SysfsError) as info:
        SysfsCounter(root=tmp_path).read()
    assert info.value.kind == "permission" and "udev" in str(info.value)


def _pwm_tree(root, npwm=2):
    chip = root / "pwmchip0"
    chip.mkdir(parents=True)
    (chip / "npwm").write_text(f"{npwm}\n")
    (chip / "export").write_text("")
    return chip


def test_pwm_export_period_duty(tmp_path):
    chip = _pwm_tree(tmp_path)
    folder = chip / "pwm1"
    folder.mkdir()                     # the kernel creates this on export; the fake does it now
    for name in ("period", "duty_cycle", "enable", "polarity"):
        (folder / name).write_text("")
    pwm = SysfsPwm(chip=0, channel=1, period_ns=50_000, root=tmp_path)
    pwm.setup()
    assert (folder / "period").read_text() == "50000"
    assert (folder / "enable").read_text() == "1"
    assert pwm.set_fraction(0.25) == 12_500
    assert (folder / "duty_cycle").read_text().startswith("12500")
    assert pwm.set_fraction(7.0) == 50_000 and pwm.set_fraction(math.nan) == 0
    pwm.disable()
    assert (folder / "enable").read_text() == "0"


def test_pwm_errors(tmp_path):
    _pwm_tree(tmp_path, npwm=1)
    with pytest.raises(SysfsError, match="channel 3 of 1"):
        SysfsPwm(channel=3, root=tmp_path).setup()
    with pytest.raises(SysfsError) as info:
        SysfsPwm(channel=0, root=tmp_path).setup()     # export did not create pwm0 here
    assert info.value.kind == "missing" and "pwm0" in info.value.path
    with pytest.raises(SysfsError, match="positive integer"):
        SysfsPwm(period_ns=0, root=tmp_path)
    with pytest.raises(SysfsError, match="setup"):
        SysfsPwm(root=tmp_path).set_fraction(0.5)
