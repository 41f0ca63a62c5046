"""A simulated CAN I/O node, backed by the physics sim, speaking the protocol of
``drivers/io_node.dbc`` on a python-can bus (the ``virtual`` interface in simulation).

Each 1 ms it publishes ENCODER_WHEELS, ENCODER_PIVOTS and BRAKE_STATUS from the simulated
encoders and amplifiers, and NODE_HEARTBEAT each 100 ms. It applies BRAKE_SETPOINT frames
with a valid CRC to the simulated amplifiers. Its watchdog is the real node's: with no valid
setpoint for its watchdog timeout (100 ms from power-up until the host's NODE_CONFIG sets
another, answered by NODE_CONFIG_ACK) it applies the safe current by itself and reports
state ``safe`` until setpoints come again. A NODE_CONFIG with a bad CRC or a zero timeout is
refused (ACK result 1) and changes nothing. Fault knobs (time windows): ``silent``
(the node sends nothing), ``corrupt`` (encoder frames go out 7 bytes long), ``error_frames``
(a protocol-violation error frame each ms), ``bus_off`` (the kernel's bus-off error frame at
the start, nothing heard inside, "restarted" at the end), ``error_passive`` (the controller
error-passive frame at the start, "active again" at the end).
"""

from __future__ import annotations

import math
from typing import Any

import can

from drivers import io_node_protocol as p


class SimIoNode:
    FACTORY_WATCHDOG_MS = 100        # until the host's NODE_CONFIG

    def __init__(self, world: Any, bus: can.BusABC, watchdog_ms: int = FACTORY_WATCHDOG_MS,
                 safe_current_a: float | None = None,
                 faults: dict[str, tuple[tuple[float, float], ...]] | None = None) -> None:
        self.world = world
        self.bus = bus
        self.watchdog_s = watchdog_ms / 1000.0
        self.safe_current_a = (world.opts.safe_current_a if safe_current_a is None
                               else safe_current_a)
        self.faults = faults or {}
        self.last_setpoint_s = -math.inf
        self.state = p.NODE_BOOT
        self.sequence = 0
        self.watchdog_trips = 0
        self.sequence_gaps = 0
        self.bad_checksums = 0
        self.configured = 0
        self._inside: dict[str, bool] = {}
        self._last_host_seq = -1
        self._next_heartbeat_s = 0.0
        def frame(frame_id: int) -> can.Message:
            return can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(8))
        self._wheels = frame(p.ENCODER_WHEELS_ID)
        self._pivots = frame(p.ENCODER_PIVOTS_ID)
        self._status = frame(p.BRAKE_STATUS_ID)
        self._heartbeat = frame(p.NODE_HEARTBEAT_ID)

    def _active(self, name: str, t: float) -> bool:
        for start, end in self.faults.get(name, ()):
            if start <= t < end:
                return True
        return False

    # ----------------------------------------------------------------- host → node
    def receive(self, now_s: float) -> None:
        """Apply every valid setpoint waiting; then the watchdog."""
        world = self.world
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
                if self._last_host_seq >= 0 and seq != (self._last_host_seq + 1) & 0xFF:
                    self.sequence_gaps += 1
                self._last_host_seq = seq
                self.last_setpoint_s = now_s
                if enable:
                    world.amp_setpoint_a[0], world.amp_setpoint_a[1] = s0, s1
                    self.state = p.NODE_ACTIVE
                else:
                    world.amp_setpoint_a[0] = world.amp_setpoint_a[1] = self.safe_current_a
                    self.state = p.NODE_SAFE
            elif msg.arbitration_id == p.NODE_CONFIG_ID:
                wd, safe, _, ok = p.unpack_config(msg.data)
                ok = ok and wd > 0
                if ok:
                    self.watchdog_s = wd / 1000.0
                    self.safe_current_a = safe
                    self.configured += 1
                ack = can.Message(arbitration_id=p.NODE_CONFIG_ACK_ID, is_extended_id=False,
                                  data=bytes(8))
                p.pack_config_ack(ack.data, round(self.watchdog_s * 1000), self.safe_current_a,
                                  0 if ok else 1)
                if not self._active("silent", now_s):
                    self.bus.send(ack)
        if self._active("forged_setpoints", now_s) and self.state == p.NODE_ACTIVE:
            # another sender's valid 0 A setpoints, after ours: the node obeys the last one
            world.amp_setpoint_a[0] = world.amp_setpoint_a[1] = 0.0
        if now_s - self.last_setpoint_s > self.watchdog_s and self.state != p.NODE_SAFE:
            # no valid setpoint in time: the node makes the brakes safe by itself
            world.amp_setpoint_a[0] = world.amp_setpoint_a[1] = self.safe_current_a
            if self.state == p.NODE_ACTIVE:
                self.watchdog_trips += 1
            self.state = p.NODE_SAFE

    # ----------------------------------------------------------------- node → host
    def _error_frame(self, cls: int, detail: int = 0) -> None:
        """What the host's kernel would deliver (include/uapi/linux/can/error.h): on the
        virtual bus the simulated node stands in for the host's own CAN controller."""
        data = bytearray(8)
        data[1] = detail
        self.bus.send(can.Message(is_error_frame=True, arbitration_id=cls, data=data))

    def _edge(self, name: str, now_s: float) -> tuple[bool, bool]:
        """(inside the window now, entered or left it since the last call)."""
        inside = self._active(name, now_s)
        changed = inside != self._inside.get(name, False)
        self._inside[name] = inside
        return inside, changed

    def publish(self, now_s: float) -> None:
        """The 1 ms frames from the simulated devices (and the 100 ms heartbeat)."""
        passive, changed = self._edge("error_passive", now_s)
        if changed:
            self._error_frame(p.CAN_ERR_CRTL, p.CAN_ERR_CRTL_RX_PASSIVE if passive
                              else p.CAN_ERR_CRTL_ACTIVE)
        bus_off, changed = self._edge("bus_off", now_s)
        if changed:
            self._error_frame(p.CAN_ERR_BUSOFF if bus_off else p.CAN_ERR_RESTARTED)
        if bus_off or self._active("silent", now_s):
            return                       # a bus-off controller hears nothing
        world = self.world
        if self._active("error_frames", now_s):
            self._error_frame(p.CAN_ERR_PROT)             # a protocol violation: counted only
        self.sequence = (self.sequence + 1) & 0xFF
        w0, p0 = world.encoder_counts(0)
        w1, p1 = world.encoder_counts(1)
        p.pack_encoder(self._wheels.data, w0, w1, self.sequence, 0)
        p.pack_encoder(self._pivots.data, p0, p1, self.sequence, 0)
        fault = 1 if world.amp_fault else 0
        coil = world.physics.coil_current_a
        p.pack_status(self._status.data, coil[0], coil[1], fault, fault, self.sequence,
                      p.NODE_FAULT if fault else self.state)
        lost, entered = self._edge("counts_lost", now_s)
        if lost and entered:
            # one frame reporting lost counts, then the good one in the same millisecond
            bad = can.Message(arbitration_id=p.ENCODER_WHEELS_ID, is_extended_id=False,
                              data=bytearray(8))
            p.pack_encoder(bad.data, w0, w1, self.sequence, p.ENCODER_STATUS_ILLEGAL_TRANSITION)
            self.bus.send(bad)
        if self._active("corrupt", now_s):
            self.bus.send(can.Message(arbitration_id=p.ENCODER_WHEELS_ID, is_extended_id=False,
                                      data=bytes(self._wheels.data[:7])))
        else:
            self.bus.send(self._wheels)
        self.bus.send(self._pivots)
        self.bus.send(self._status)
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + 0.1
            state = p.NODE_FAULT if self._active("node_fault", now_s) else self.state
            p.pack_heartbeat(self._heartbeat.data, state, fault, self.watchdog_trips,
                             self.sequence_gaps, int(now_s * 100))
            self.bus.send(self._heartbeat)
