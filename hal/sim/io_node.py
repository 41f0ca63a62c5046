"""A simulated CAN I/O node, backed by the physics sim, speaking the protocol of
``drivers/io_node.dbc`` (version 2) on a python-can bus (the ``virtual`` interface in
simulation).

Each tick of its 1 ms clock it publishes ENCODER_WHEELS, ENCODER_PIVOTS and BRAKE_STATUS
from the simulated encoders and amplifiers, each with the tick and the E2E CRC, and
NODE_HEARTBEAT each 100 ticks. Every frame is stamped with the simulated time it went out
(python-can's ``preserve_timestamps``), standing in for the kernel's receive time on
socketcan. It applies BRAKE_SETPOINT frames with a valid CRC to the simulated amplifiers,
whoever sent them. Its watchdog is the real node's: with no valid setpoint for its watchdog
timeout (100 ms from power-up until the host's NODE_CONFIG sets another, answered by
NODE_CONFIG_ACK) it applies the safe current by itself and reports state ``safe`` until
setpoints come again. A NODE_CONFIG with a bad CRC or a zero timeout is refused (ACK
result 1) and changes nothing.

Fault knobs (``[sim.can.faults]``, time windows unless said; docs/hal.md): ``silent``,
``corrupt`` (encoder frames 7 bytes long), ``error_frames``, ``bus_off``, ``error_passive``,
``forged_setpoints`` (another sender's valid 0 A setpoints after ours), ``forged_hidden``
(the same, heard by the node only), ``amplifier_ignores`` (its amplifiers apply 0 A),
``node_fault``,
``counts_lost``, ``frozen`` (the last frames again, unchanged), ``replay`` (the frames of
``replay_delay_s`` ago sent again after the current ones), ``pivot_glitches`` and
``pivot_offset`` (in the pivot counts the node sends). Every ``IMU_PERIOD_TICKS`` it also
sends IMU_MOTION with the simulated IMU's newest sample.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import can

from drivers import io_node_protocol as p

Windows = tuple[tuple[float, float], ...]
# pivot_offset rises over this long: 20°/s for 10°, slower than any pivot-rate limit, so
# only the kinematic cross-check can see it
PIVOT_OFFSET_RAMP_S = 0.5


def pivot_offset_deg(offsets: tuple[tuple[float, float, int, float], ...], caster: int,
                     t: float, ramp_s: float) -> float:
    """The ``pivot_offset`` knob's offset of one caster at ``t`` (degrees): each
    ``(start_s, end_s, caster, degrees)`` rises linearly over ``ramp_s`` from its start (a
    coupling slipping, slower than any plausible swivel) and holds until its end."""
    total = 0.0
    for start, end, i, degrees in offsets:
        if i == caster and start <= t < end:
            rise = 1.0 if ramp_s <= 0.0 else min(1.0, (t - start) / ramp_s)
            total += degrees * rise
    return total


class SimIoNode:
    FACTORY_WATCHDOG_MS = 100        # until the host's NODE_CONFIG

    def __init__(self, world: Any, bus: can.BusABC, watchdog_ms: int = FACTORY_WATCHDOG_MS,
                 safe_current_a: float | None = None,
                 faults: dict[str, Any] | None = None,
                 forger_bus: can.BusABC | None = None) -> None:
        self.world = world
        self.bus = bus
        self.forger_bus = forger_bus
        self.watchdog_s = watchdog_ms / 1000.0
        self.safe_current_a = (world.opts.safe_current_a if safe_current_a is None
                               else safe_current_a)
        self.faults = faults or {}
        self.last_setpoint_s = -math.inf
        self.state = p.NODE_BOOT
        self.tick = -1
        self.watchdog_trips = 0
        self.sequence_gaps = 0
        self.bad_checksums = 0
        self.configured = 0
        self.forged = 0
        self._inside: dict[str, bool] = {}
        self._last_host_seq = -1
        self._next_heartbeat_tick = 0
        self._forger_seq = 0
        self._pivot_glitch_next = 0
        self._pivot_glitch_counts = [0, 0]
        self._lost_pending: can.Message | None = None   # counts_lost: sent with the next tick
        delay = float(self.faults.get("replay_delay_s", 0.002))
        self._replay_ticks = max(1, round(delay / p.TICK_S))
        self._history: deque[tuple[int, list[bytes]]] = deque(maxlen=self._replay_ticks + 1)
        def frame(frame_id: int) -> can.Message:
            return can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(8))
        self._wheels = frame(p.ENCODER_WHEELS_ID)
        self._pivots = frame(p.ENCODER_PIVOTS_ID)
        self._status = frame(p.BRAKE_STATUS_ID)
        self._heartbeat = frame(p.NODE_HEARTBEAT_ID)
        self._imu = frame(p.IMU_MOTION_ID)
        self._next_imu_tick = 0
        self._forged = frame(p.BRAKE_SETPOINT_ID)

    def _active(self, name: str, t: float) -> bool:
        for start, end in self.faults.get(name, ()):
            if start <= t < end:
                return True
        return False

    def _send(self, msg: can.Message, now_s: float) -> None:
        # (python-can's 0.0 means "no stamp": the host would take its own now instead)
        msg.timestamp = now_s if now_s > 0.0 else 1e-9
        self.bus.send(msg)

    # ----------------------------------------------------------------- host → node
    def receive(self, now_s: float) -> None:
        """Apply every valid setpoint waiting, in the order sent; then the watchdog."""
        world = self.world
        if self.forger_bus is not None and self._active("forged_setpoints", now_s):
            # another program on the bus: valid 0 A setpoints (right ID, length, CRC), after
            # ours each millisecond
            self._forger_seq = (self._forger_seq + 1) & 0xFF
            p.pack_setpoint(self._forged.data, 0.0, 0.0, self._forger_seq, True)
            self._forged.timestamp = now_s
            self.forger_bus.send(self._forged)
            self.forged += 1
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            if msg.is_error_frame or len(msg.data) != 8:
                continue
            if msg.arbitration_id == p.BRAKE_SETPOINT_ID:
                s0, s1, seq, enable, ok = p.unpack_setpoint(msg.data)
                if not ok:
                    self.bad_checksums += 1
                    continue
                self._apply(s0, s1, seq, bool(enable), now_s)
            elif msg.arbitration_id == p.NODE_CONFIG_ID:
                wd, safe, reset, ok = p.unpack_config(msg.data)
                ok = ok and wd > 0
                if ok:
                    self.watchdog_s = wd / 1000.0
                    self.safe_current_a = safe
                    self.configured += 1
                    if reset:
                        self.watchdog_trips = self.sequence_gaps = 0
                ack = can.Message(arbitration_id=p.NODE_CONFIG_ACK_ID, is_extended_id=False,
                                  data=bytes(8))
                p.pack_config_ack(ack.data, round(self.watchdog_s * 1000), self.safe_current_a,
                                  0 if ok else 1, max(self.tick, 0))
                if not self._active("silent", now_s):
                    self._send(ack, now_s)
        # the node's amplifier stages apply 0 A whatever they are told; the readback (the
        # coil current) says so
        world.amp_ignoring = self._active("amplifier_ignores", now_s)
        if self._active("forged_hidden", now_s) and self.state == p.NODE_ACTIVE:
            # a forger whose frames only the node hears (its socket's loopback off): valid
            # 0 A setpoints after ours, with its own sequence numbers
            self._forger_seq = (self._forger_seq + 37) & 0xFF
            self._apply(0.0, 0.0, self._forger_seq, True, now_s)
            self.forged += 1
        if now_s - self.last_setpoint_s > self.watchdog_s and self.state != p.NODE_SAFE:
            # no valid setpoint in time: the node makes the brakes safe by itself
            world.amp_setpoint_a[0] = world.amp_setpoint_a[1] = self.safe_current_a
            if self.state == p.NODE_ACTIVE:
                self.watchdog_trips += 1
            self.state = p.NODE_SAFE

    def _apply(self, s0: float, s1: float, seq: int, enable: bool, now_s: float) -> None:
        """One valid BRAKE_SETPOINT, whoever sent it: the node obeys the last one and counts
        the sequence numbers that do not follow on."""
        if self._last_host_seq >= 0 and seq != (self._last_host_seq + 1) & 0xFF:
            self.sequence_gaps += 1
        self._last_host_seq = seq
        self.last_setpoint_s = now_s
        world = self.world
        if enable:
            world.amp_setpoint_a[0], world.amp_setpoint_a[1] = s0, s1
            self.state = p.NODE_ACTIVE
        else:
            world.amp_setpoint_a[0] = world.amp_setpoint_a[1] = self.safe_current_a
            self.state = p.NODE_SAFE

    # ----------------------------------------------------------------- node → host
    def _error_frame(self, cls: int, now_s: float, detail: int = 0) -> None:
        """What the host's kernel would deliver (include/uapi/linux/can/error.h): on the
        virtual bus the simulated node stands in for the host's own CAN controller."""
        data = bytearray(8)
        data[1] = detail
        self._send(can.Message(is_error_frame=True, arbitration_id=cls, data=data), now_s)

    def _edge(self, name: str, now_s: float) -> tuple[bool, bool]:
        """(inside the window now, entered or left it since the last call)."""
        inside = self._active(name, now_s)
        changed = inside != self._inside.get(name, False)
        self._inside[name] = inside
        return inside, changed

    def _pivot_counts(self, i: int, counts: int, now_s: float) -> int:
        offsets = self.faults.get("pivot_offset", ())
        if offsets:
            degrees = pivot_offset_deg(offsets, i, now_s, PIVOT_OFFSET_RAMP_S)
            counts += round(degrees / 360.0 * self.world.opts.pivot_counts_per_rev)
        return counts + self._pivot_glitch_counts[i]

    def publish(self, now_s: float) -> None:
        """The frames of each node tick passed since the last call (one set per tick that
        the host could see: the newest), and the heartbeat each 100 ticks."""
        tick = math.floor(now_s / p.TICK_S + 1e-6)
        if tick <= self.tick:
            return                       # the node's clock has not ticked since
        self.tick = tick
        passive, changed = self._edge("error_passive", now_s)
        if changed:
            self._error_frame(p.CAN_ERR_CRTL, now_s, p.CAN_ERR_CRTL_RX_PASSIVE if passive
                              else p.CAN_ERR_CRTL_ACTIVE)
        bus_off, changed = self._edge("bus_off", now_s)
        if changed:
            self._error_frame(p.CAN_ERR_BUSOFF if bus_off else p.CAN_ERR_RESTARTED, now_s)
        if bus_off or self._active("silent", now_s):
            return                       # a bus-off controller hears nothing
        world = self.world
        if self._active("error_frames", now_s):
            self._error_frame(p.CAN_ERR_PROT, now_s)      # a protocol violation: counted only
        frozen = self._active("frozen", now_s) and bool(self._history)
        if frozen:
            # the node repeats its last frames unchanged: same tick, same counts, same CRC
            for data, msg in zip(self._history[-1][1], (self._wheels, self._pivots,
                                                        self._status), strict=True):
                msg.data[:] = data
                self._send(msg, now_s)
            return
        glitches = self.faults.get("pivot_glitches", ())
        while (self._pivot_glitch_next < len(glitches)
               and glitches[self._pivot_glitch_next][0] <= now_s):
            _, caster, degrees = glitches[self._pivot_glitch_next]
            self._pivot_glitch_counts[caster] += round(
                degrees / 360.0 * world.opts.pivot_counts_per_rev)
            self._pivot_glitch_next += 1
        w0, p0 = world.encoder_counts(0)
        w1, p1 = world.encoder_counts(1)
        p0 = self._pivot_counts(0, p0, now_s)
        p1 = self._pivot_counts(1, p1, now_s)
        p.pack_encoder(self._wheels.data, p.ENCODER_WHEELS_ID, w0, w1, tick, 0)
        grip_a, grip_b = world.grip_channels()
        p.pack_encoder(self._pivots.data, p.ENCODER_PIVOTS_ID, p0, p1, tick,
                       p.pivot_status(0, grip_a, grip_b, world.reset_pressed()))
        fault = p.AMP_OPEN_COIL if world.amp_fault else 0
        coil = world.physics.coil_current_a
        p.pack_status(self._status.data, coil[0], coil[1], tick, fault, fault,
                      p.NODE_FAULT if fault else self.state)
        lost, entered = self._edge("counts_lost", now_s)
        held_back = lost and entered
        if held_back:
            # this tick's wheel frame reports lost counts, and goes out with the next tick's
            # good frame after it: one poll sees both (a host a millisecond late)
            bad = can.Message(arbitration_id=p.ENCODER_WHEELS_ID, is_extended_id=False,
                              data=bytearray(8))
            p.pack_encoder(bad.data, p.ENCODER_WHEELS_ID, w0, w1, tick,
                           p.ENCODER_STATUS_ILLEGAL_TRANSITION)
            self._lost_pending = bad
        elif self._lost_pending is not None:
            self._send(self._lost_pending, now_s)
            self._lost_pending = None
        if self._active("corrupt", now_s):
            self._send(can.Message(arbitration_id=p.ENCODER_WHEELS_ID, is_extended_id=False,
                                   data=bytes(self._wheels.data[:7])), now_s)
        elif not held_back:
            self._send(self._wheels, now_s)
        self._send(self._pivots, now_s)
        self._send(self._status, now_s)
        if tick >= self._next_imu_tick and world.imu_sequence >= 0 and not world.imu_silent:
            # the IMU's newest sample, latched at this tick (every IMU_PERIOD_TICKS, or at
            # the first tick past one if the node was stepped coarsely)
            self._next_imu_tick = (tick // p.IMU_PERIOD_TICKS + 1) * p.IMU_PERIOD_TICKS
            p.pack_imu(self._imu.data, world.imu_gyro_z_rad_s, world.imu_accel_m_s2[0],
                       world.imu_accel_m_s2[1], tick)
            self._send(self._imu, now_s)
        self._history.append((tick, [bytes(self._wheels.data), bytes(self._pivots.data),
                                     bytes(self._status.data)]))
        if self._active("replay", now_s) and len(self._history) > self._replay_ticks:
            # the frames of replay_delay_s ago, sent again after the current ones
            old_tick, old = self._history[0]
            for data, frame_id in zip(old, (p.ENCODER_WHEELS_ID, p.ENCODER_PIVOTS_ID,
                                            p.BRAKE_STATUS_ID), strict=True):
                self._send(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                       data=data), now_s)
        if tick >= self._next_heartbeat_tick:
            self._next_heartbeat_tick = tick + 100
            state = p.NODE_FAULT if self._active("node_fault", now_s) else self.state
            p.pack_heartbeat(self._heartbeat.data, state, fault, self.watchdog_trips,
                             self.sequence_gaps, tick)
            self._send(self._heartbeat, now_s)
