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
* ``"corrupt"`` — a frame with the wrong length (counted; the newest good values are kept);
* sequence gaps, error frames and stale frames are counted in :attr:`IoNodeClient.counters`.
"""

from __future__ import annotations

import can

from . import io_node_protocol as p


class IoNodeError(Exception):
    def __init__(self, kind: str, message: str) -> None:
        self.kind = kind
        super().__init__(message)


class IoNodeClient:
    """Owns one python-can bus to the node; not thread-safe (the loop's thread uses it)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.wheel_counts = [0, 0]
        self.pivot_counts = [0, 0]
        self.encoder_sequence = -1
        self.encoder_time_s = float("-inf")
        self.pivot_sequence = -1
        self.currents_a = [0.0, 0.0]
        self.faults = [0, 0]
        self.node_state = p.NODE_BOOT
        self.status_time_s = float("-inf")
        self.heartbeat = (p.NODE_BOOT, 0, 0, 0, 0)
        self.heartbeat_time_s = float("-inf")
        self.config_ack: tuple[int, float, int] | None = None
        self.counters = {"frames": 0, "sequence_gaps": 0, "corrupt": 0, "error_frames": 0,
                         "unknown": 0, "send_errors": 0, "error_passive": 0}
        self.bus_state = can.BusState.ACTIVE
        self._reported_state = can.BusState.ACTIVE
        self.encoder_status = 0
        self.pivot_status = 0
        self.encoder_status_seen = 0
        self.pivot_time_s = float("-inf")
        self._setpoint_sequence = 0
        # one message reused for every setpoint: packed in place (python-can copies it
        # for the receivers of a virtual bus, and socketcan serialises it at once)
        self._message = can.Message(arbitration_id=p.BRAKE_SETPOINT_ID, is_extended_id=False,
                                    data=bytes(8), dlc=8)
        self._out = self._message.data

    def poll(self, now_s: float) -> int:
        """Drain the receive queue; returns the number of frames taken. The encoder status
        bits are OR-ed over every frame of the poll (``encoder_status_seen``), so a frame
        that reports lost counts is not hidden by a good one after it."""
        taken = 0
        self.encoder_status_seen = 0
        counters = self.counters
        recv = self.bus.recv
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
            if len(data) != 8:
                counters["corrupt"] += 1
                continue
            if frame_id == p.ENCODER_WHEELS_ID:
                c0, c1, seq, status = p.unpack_encoder(data)
                if self.encoder_sequence >= 0 and seq != (self.encoder_sequence + 1) & 0xFF:
                    counters["sequence_gaps"] += 1
                self.wheel_counts[0], self.wheel_counts[1] = c0, c1
                self.encoder_sequence = seq
                self.encoder_status = status
                self.encoder_status_seen |= status
                self.encoder_time_s = now_s
            elif frame_id == p.ENCODER_PIVOTS_ID:
                c0, c1, seq, status = p.unpack_encoder(data)
                self.pivot_counts[0], self.pivot_counts[1] = c0, c1
                self.pivot_sequence = seq
                self.pivot_status = status
                self.encoder_status_seen |= status
                self.pivot_time_s = now_s
            elif frame_id == p.BRAKE_STATUS_ID:
                i0, i1, f0, f1, _, node_state = p.unpack_status(data)
                self.currents_a[0], self.currents_a[1] = i0, i1
                self.faults[0], self.faults[1] = f0, f1
                self.node_state = node_state
                self.status_time_s = now_s
            elif frame_id == p.NODE_HEARTBEAT_ID:
                self.heartbeat = p.unpack_heartbeat(data)
                self.heartbeat_time_s = now_s
            elif frame_id == p.NODE_CONFIG_ACK_ID:
                self.config_ack = p.unpack_config_ack(data)
            else:
                counters["unknown"] += 1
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
        """Send NODE_CONFIG; the node answers with NODE_CONFIG_ACK, which :meth:`poll` keeps
        in :attr:`config_ack` (cleared here so a stale answer cannot pass for this one)."""
        out = bytearray(8)
        p.pack_config(out, watchdog_ms, safe_current_a)
        self.config_ack = None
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
        return True
