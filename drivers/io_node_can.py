"""Host side of the CAN I/O node over python-can (any interface: socketcan on the robot,
``virtual`` in simulation and tests).

:meth:`IoNodeClient.poll` drains every frame waiting (never blocks) and keeps the newest
decoded values; :meth:`IoNodeClient.send_setpoints` sends one BRAKE_SETPOINT. Everything
that goes wrong on the wire is counted and, where the caller must act, raised as an
:class:`IoNodeError` with a ``kind`` (this layer knows nothing of the HAL; the HAL backend
maps kinds to its error tree):

* ``"bus"`` — the interface refused to send (transmit queue full, ENOBUFS) or to receive
  (the interface went down), or the controller is bus-off: python-can's
  ``BusState.ERROR`` on interfaces that track it, or on socketcan the kernel's error frame
  with ``CAN_ERR_BUSOFF``;
* error-passive (``BusState.PASSIVE``, or an error frame with ``CAN_ERR_CRTL`` and the
  RX/TX passive bits: the error counter passed 127, but frames still go through) is a
  warning, not an error: each entry is counted in ``counters["error_passive"]`` and
  :attr:`bus_state` tells the state. Whatever it costs in frames the HAL's sample-age
  watchdog sees;
* ``"config"`` — the node refused NODE_CONFIG or echoed other values in NODE_CONFIG_ACK;
* frames refused (wrong length, failed E2E CRC, tick going back, stamped in the future) are
  counted and leave the newest good values in place; :attr:`IoNodeClient.rejected` tells
  the HAL, which faults;
* sequence gaps, repeated frames and error frames are counted in
  :attr:`IoNodeClient.counters`.
"""

from __future__ import annotations

import math

import can

from . import io_node_protocol as p
from .source_time import LeastDelayClock

_NODE_FRAMES = frozenset((p.ENCODER_WHEELS_ID, p.ENCODER_PIVOTS_ID, p.BRAKE_STATUS_ID,
                          p.IMU_MOTION_ID, p.NODE_HEARTBEAT_ID, p.NODE_CONFIG_ACK_ID))
_HOST_FRAMES = frozenset((p.BRAKE_SETPOINT_ID, p.NODE_CONFIG_ID))


class IoNodeError(Exception):
    def __init__(self, kind: str, message: str) -> None:
        self.kind = kind
        super().__init__(message)


# streams of node frames, each with its own newest tick
WHEELS, PIVOTS, STATUS, HEARTBEAT, IMU = 0, 1, 2, 3, 4
STREAMS = 5
# a frame stamped later than this after the host's now: the timestamps are not in the
# host clock's base (they would make every sample look fresh): refused
FUTURE_TOLERANCE_S = 0.002
# a frame's tick may run ahead of its arrival time since the stream's previous frame by at
# most this (frames are stamped by the kernel as they come off the wire, in order)
TICK_JUMP_TOLERANCE_S = 0.005
# the bus stamps' base moving by more than this between polls is a clock step: the time
# mapping is learned anew
BASE_STEP_S = 0.001
RELEARN_S = 0.02


class IoNodeClient:
    """Owns one python-can bus to the node; not thread-safe (the loop's thread uses it).

    **Freshness and order come from the node.** Each frame's 16-bit tick (the node's 1 ms
    clock) is unwrapped against the newest tick seen; per stream (wheels, pivots, status,
    heartbeat) a frame is *new* only if its tick advanced. A repeated tick is counted
    (``repeated``: CAN itself can deliver a frame twice when an error hits the last bit of
    its end-of-frame) and ignored; a tick that goes back is counted (``out_of_order``) and
    rejected. Rejections (wrong length, E2E CRC, out of order, timestamps from the future)
    increase :attr:`rejected` and set :attr:`rejection`; the HAL faults on them.

    **Time.** Node ticks map to host time through an offset, the least delay seen between
    a frame's tick and its arrival (``msg.timestamp``: the kernel's receive time on
    socketcan), allowed to grow by 200 ppm (:mod:`drivers.source_time`). A
    sample's host time is its tick
    plus the offset: as old as the node latched it, never younger than its arrival, and
    spaced by node ticks, so a late poll or a jittery host cannot make counts look faster.
    ``poll``'s ``bus_time_offset_s`` converts ``msg.timestamp`` into the host clock's base
    (socketcan stamps CLOCK_REALTIME; the loop's clock is CLOCK_MONOTONIC).
    """

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.wheel_counts = [0, 0]
        self.pivot_counts = [0, 0]
        self.currents_a = [0.0, 0.0]
        self.faults = [0, 0]
        self.faults_seen = 0                  # OR of every BRAKE_STATUS fault bit in a poll
        self.node_state = p.NODE_BOOT
        self.node_fault_seen = False          # any frame of a poll said NODE_FAULT
        self.heartbeat = (p.NODE_BOOT, 0, 0, 0, 0)
        self.config_ack: tuple[int, float, int] | None = None
        self.counters = {"frames": 0, "sequence_gaps": 0, "corrupt": 0, "crc": 0,
                         "repeated": 0, "out_of_order": 0, "foreign": 0, "error_frames": 0,
                         "unknown": 0, "send_errors": 0, "error_passive": 0}
        self.rejected = 0
        self.rejection = ""
        self.bus_state = can.BusState.ACTIVE
        self._reported_state = can.BusState.ACTIVE
        self.encoder_status = 0
        self.pivot_status = 0
        # the grip switch's channels, from the newest ENCODER_PIVOTS (A open, B closed:
        # released, until a frame says otherwise)
        self.grip_a = False
        self.grip_b = True
        self.reset_pressed = False            # the node's reset button, same frame
        # a frame of this poll with the grip not gripped, and its channels
        self.grip_released_seen = False
        self.grip_released_a = False
        self.grip_released_b = True
        self.encoder_status_seen = 0
        # per stream: the unwrapped tick of its newest accepted frame (-1: none yet)
        self.ticks = [-1] * STREAMS
        self.newest_tick = -1
        # the IMU's newest sample: yaw rate (rad/s), specific force x, y (m/s²)
        self.imu = [0.0, 0.0, 0.0]
        self._last_data = [bytearray(8) for _ in range(STREAMS)]   # each stream's newest
        self._last_arrival = [-math.inf] * STREAMS
        self._base_s = math.nan               # the last poll's bus_time_offset_s
        self._relearn_until = -math.inf
        self._follow = False
        self._awaiting_config = False         # a NODE_CONFIG of ours waits for its ACK
        self.clock = LeastDelayClock()        # node ticks → host time
        self._setpoint_sequence = 0
        # one message reused for every setpoint: packed in place (python-can copies it
        # for the receivers of a virtual bus, and socketcan serialises it at once)
        self._message = can.Message(arbitration_id=p.BRAKE_SETPOINT_ID, is_extended_id=False,
                                    data=bytes(8), dlc=8)
        self._out = self._message.data

    # --------------------------------------------------------------------- time
    def host_time(self, tick: int) -> float:
        """Host-clock time of an unwrapped node tick (−inf before any frame)."""
        if tick < 0:
            return -math.inf
        return self.clock.host_time(tick * p.TICK_S)

    @property
    def encoder_tick(self) -> int:
        """The tick of the newest complete encoder sample: both halves have reached it."""
        w, q = self.ticks[WHEELS], self.ticks[PIVOTS]
        return w if w < q else q

    @property
    def encoder_time_s(self) -> float:
        return self.host_time(self.encoder_tick)

    @property
    def imu_time_s(self) -> float:
        return self.host_time(self.ticks[IMU])

    @property
    def status_time_s(self) -> float:
        return self.host_time(self.ticks[STATUS])

    @property
    def heartbeat_time_s(self) -> float:
        return self.host_time(self.ticks[HEARTBEAT])

    def _reject(self, counter: str, reason: str) -> None:
        self.counters[counter] += 1
        self.rejected += 1
        self.rejection = reason

    def _advance(self, stream: int, tick16: int, msg: can.Message, now_s: float,
                 base_s: float) -> bool:
        """Unwrap a frame's tick; True if it is new for its stream (see the class doc)."""
        newest = self.newest_tick
        tick = tick16 if newest < 0 else newest + p.tick_delta(tick16, newest & 0xFFFF)
        last = self.ticks[stream]
        data = msg.data
        stamp = msg.timestamp
        arrival = stamp + base_s if stamp else now_s
        if last >= 0:
            if tick == last:
                if data != self._last_data[stream]:
                    # the same tick with other values: two senders of this frame (CAN's own
                    # double reception repeats a frame bit for bit)
                    self._reject("foreign", f"frame 0x{msg.arbitration_id:03x} twice for tick "
                                            f"{tick16} with different data: a second sender")
                else:
                    self.counters["repeated"] += 1
                return False
            if tick < last:
                self._reject("out_of_order", f"frame 0x{msg.arbitration_id:03x} out of order: "
                                             f"tick {tick16} after {last & 0xFFFF} (a replay, "
                                             "or a second sender)")
                return False
            advance_s = (tick - last) * p.TICK_S
            elapsed_s = arrival - self._last_arrival[stream]
            if advance_s > elapsed_s + TICK_JUMP_TOLERANCE_S:
                # the node's clock ran ahead of the time its frames took to come: a node
                # that restarted (its tick began again), a replay from a tick wrap ago
                # (65.5 s), or a second sender
                self._reject("out_of_order", f"frame 0x{msg.arbitration_id:03x}: tick jumped "
                                             f"{advance_s * 1e3:.0f} ms in "
                                             f"{elapsed_s * 1e3:.0f} ms (the node restarted, "
                                             "a replay, or a second sender)")
                return False
            if stream == WHEELS and tick > last + 1:
                self.counters["sequence_gaps"] += tick - last - 1
        if arrival > now_s + FUTURE_TOLERANCE_S:
            self._reject("corrupt", f"frame 0x{msg.arbitration_id:03x} stamped "
                                    f"{(arrival - now_s) * 1e3:.1f} ms in the future: the bus "
                                    "timestamps are not in the host clock's base")
            return False
        self._last_data[stream][:] = data
        self._last_arrival[stream] = arrival
        if self._follow:
            self._last_arrival[stream] = -math.inf
        self.clock.observe(tick * p.TICK_S, arrival, self._follow)
        if tick > newest:
            self.newest_tick = tick
        self.ticks[stream] = tick
        return True

    # --------------------------------------------------------------------- receive
    def poll(self, now_s: float, bus_time_offset_s: float = 0.0) -> int:
        """Drain the receive queue; returns the number of frames taken. Status bits are
        OR-ed over every frame of the poll (``encoder_status_seen``, ``faults_seen``,
        ``node_fault_seen``), so a frame that reports a problem is not hidden by a good one
        after it."""
        taken = 0
        base = self._base_s
        if not abs(bus_time_offset_s - base) <= BASE_STEP_S:     # (also the first poll)
            if base == base:
                # the wall clock stepped: frames still queued were stamped in the old base.
                # For RELEARN_S the mapping follows each frame's own delay (no least-delay
                # minimum, no tick-jump check against arrivals from before the step)
                self._relearn_until = now_s + RELEARN_S
                last = self._last_arrival
                for k in range(STREAMS):
                    last[k] = -math.inf
            self._base_s = bus_time_offset_s
        self._follow = now_s < self._relearn_until
        self.encoder_status_seen = 0
        self.faults_seen = 0
        self.node_fault_seen = False
        self.grip_released_seen = False
        counters = self.counters
        recv = self.bus.recv
        e2e_ok = p.e2e_ok
        while True:
            try:
                msg = recv(timeout=0.0)
            except can.CanError as exc:        # the interface went down (ENETDOWN, …)
                raise IoNodeError("bus", f"receive failed: {exc}") from None
            if msg is None:
                break
            taken += 1
            counters["frames"] += 1
            if msg.is_error_frame:
                counters["error_frames"] += 1
                self._error_frame(msg)
                continue
            frame_id = msg.arbitration_id
            data = msg.data
            if frame_id not in _NODE_FRAMES:
                if frame_id in _HOST_FRAMES:
                    # we never receive our own frames (python-can's receive_own_messages is
                    # off): a setpoint or a config here comes from another sender — another
                    # program on this computer or another node on the wire
                    self._reject("foreign", f"another sender of frame 0x{frame_id:03x} "
                                            "(ours alone) on the bus")
                else:
                    counters["unknown"] += 1
                continue
            if len(data) != 8:
                self._reject("corrupt", f"frame 0x{frame_id:03x} with {len(data)} bytes "
                                        "(8 expected)")
                continue
            if not e2e_ok(frame_id, data):
                self._reject("crc", f"frame 0x{frame_id:03x} fails its E2E CRC")
                continue
            if frame_id == p.ENCODER_WHEELS_ID:
                c0, c1, tick, status = p.unpack_encoder(data)
                self.encoder_status_seen |= status
                if self._advance(WHEELS, tick, msg, now_s, bus_time_offset_s):
                    self.wheel_counts[0], self.wheel_counts[1] = c0, c1
                    self.encoder_status = status
            elif frame_id == p.ENCODER_PIVOTS_ID:
                c0, c1, tick, status = p.unpack_encoder(data)
                if status & p.PIVOT_STATUS_RESERVED:
                    self._reject("corrupt", f"ENCODER_PIVOTS with its reserved status bit set "
                                            f"(0x{status:02x})")
                    continue
                decoder = status & p.ENCODER_STATUS_MASK
                self.encoder_status_seen |= decoder
                grip_a, grip_b = bool(status & p.GRIP_A), bool(status & p.GRIP_B)
                if not grip_a or grip_b:
                    # released (or the channels alike) in any frame of the poll counts: a
                    # gripped frame after it in the same poll must not hide it
                    self.grip_released_seen = True
                    self.grip_released_a, self.grip_released_b = grip_a, grip_b
                if self._advance(PIVOTS, tick, msg, now_s, bus_time_offset_s):
                    self.pivot_counts[0], self.pivot_counts[1] = c0, c1
                    self.pivot_status = decoder
                    self.grip_a, self.grip_b = grip_a, grip_b
                    self.reset_pressed = bool(status & p.RESET_BUTTON)
            elif frame_id == p.BRAKE_STATUS_ID:
                i0, i1, tick, f0, f1, node_state = p.unpack_status(data)
                self.faults_seen |= f0 | f1
                if node_state == p.NODE_FAULT:
                    self.node_fault_seen = True
                if self._advance(STATUS, tick, msg, now_s, bus_time_offset_s):
                    self.currents_a[0], self.currents_a[1] = i0, i1
                    self.faults[0], self.faults[1] = f0, f1
                    self.node_state = node_state
            elif frame_id == p.IMU_MOTION_ID:
                g, ax, ay, low = p.unpack_imu(data)
                # the frame carries the tick's low byte: unwrapped against the newest full
                # tick (the node latched it at most a few ms before the newest frame); before
                # any full tick there is nothing to unwrap it against, and it is dropped
                newest = self.newest_tick
                if newest < 0:
                    continue
                tick16 = (newest + ((low - newest + 0x80) & 0xFF) - 0x80) & 0xFFFF
                if self._advance(IMU, tick16, msg, now_s, bus_time_offset_s):
                    imu = self.imu
                    imu[0], imu[1], imu[2] = g, ax, ay
            elif frame_id == p.NODE_HEARTBEAT_ID:
                beat = p.unpack_heartbeat(data)
                if beat[0] == p.NODE_FAULT:
                    self.node_fault_seen = True
                if self._advance(HEARTBEAT, beat[4], msg, now_s, bus_time_offset_s):
                    self.heartbeat = beat
            elif self._awaiting_config:                  # NODE_CONFIG_ACK
                self.config_ack = p.unpack_config_ack(data)
            else:
                # an answer to a NODE_CONFIG we did not send: someone reconfigured the node
                # (its watchdog, its safe current)
                self._reject("foreign", "NODE_CONFIG_ACK without a NODE_CONFIG of ours: "
                                        "another sender reconfigured the I/O node")
        # interfaces that track the controller state report it here (socketcan does not:
        # it reports the changes as error frames, handled above)
        state = getattr(self.bus, "state", can.BusState.ACTIVE)
        if state is not self._reported_state:
            self._reported_state = state
            self._set_state(state)
        if self.bus_state is can.BusState.ERROR:
            raise IoNodeError("bus", "CAN bus-off" + (" (bus state ERROR)" if state is
                                                       can.BusState.ERROR else
                                                       " (error frame from the controller)"))
        return taken

    def _set_state(self, state: can.BusState) -> None:
        if state is can.BusState.PASSIVE and self.bus_state is not can.BusState.PASSIVE:
            self.counters["error_passive"] += 1
        self.bus_state = state

    def _error_frame(self, msg: can.Message) -> None:
        """A Linux kernel error frame (include/uapi/linux/can/error.h): the error class in
        the ID, details in the data. Bus-off and error-passive change the state; the rest
        (protocol violations, missing ACKs, …) is only counted."""
        cls = msg.arbitration_id
        data = msg.data
        if cls & p.CAN_ERR_BUSOFF:
            self._set_state(can.BusState.ERROR)
        elif cls & p.CAN_ERR_RESTARTED:
            self._set_state(can.BusState.ACTIVE)
        elif cls & p.CAN_ERR_CRTL and len(data) > 1:
            if data[1] & (p.CAN_ERR_CRTL_RX_PASSIVE | p.CAN_ERR_CRTL_TX_PASSIVE):
                self._set_state(can.BusState.PASSIVE)
            elif data[1] & p.CAN_ERR_CRTL_ACTIVE:
                self._set_state(can.BusState.ACTIVE)

    def send_setpoints(self, current_0_a: float, current_1_a: float, enable: bool = True) -> None:
        self._setpoint_sequence = (self._setpoint_sequence + 1) & 0xFF
        p.pack_setpoint(self._out, current_0_a, current_1_a, self._setpoint_sequence, enable)
        try:
            self.bus.send(self._message, timeout=0.0)
        except can.CanError as exc:          # ENOBUFS (queue full), bus-off, interface gone
            self.counters["send_errors"] += 1
            raise IoNodeError("bus", f"send failed: {exc}") from None

    def send_config(self, watchdog_ms: int, safe_current_a: float) -> None:
        """Send NODE_CONFIG (and reset the node's watchdog-trip and sequence-gap counters,
        which the HAL watches from then on); the node answers with NODE_CONFIG_ACK, which
        :meth:`poll` keeps in :attr:`config_ack` (cleared here so a stale answer cannot pass
        for this one)."""
        out = bytearray(8)
        p.pack_config(out, watchdog_ms, safe_current_a, counter_reset=True)
        self.config_ack = None
        self._awaiting_config = True
        try:
            self.bus.send(can.Message(arbitration_id=p.NODE_CONFIG_ID, is_extended_id=False,
                                      data=out), timeout=0.1)
        except can.CanError as exc:
            raise IoNodeError("bus", f"config send failed: {exc}") from None

    def check_config_ack(self, watchdog_ms: int, safe_current_a: float) -> bool:
        """False while no NODE_CONFIG_ACK has come; True when it echoes what was sent;
        raises ``"config"`` when the node refused the frame or applied other values."""
        ack = self.config_ack
        if ack is None:
            return False
        wd, safe, result = ack
        if result != 0:
            raise IoNodeError("config", f"the I/O node rejected NODE_CONFIG (result {result}: "
                                        "checksum or range)")
        want_safe = p.current_to_raw(safe_current_a) * p.CURRENT_LSB_A
        if wd != watchdog_ms or abs(safe - want_safe) > 1e-9:
            raise IoNodeError("config", f"the I/O node applied watchdog {wd} ms, safe current "
                                        f"{safe:.4f} A; sent {watchdog_ms} ms, "
                                        f"{safe_current_a:.4f} A")
        self._awaiting_config = False
        return True
