"""HAL devices on the CAN I/O node (``drivers/io_node_can.py``): the encoder bank and the
brake amplifiers. The driver's error kinds map onto the HAL's error tree here."""

from __future__ import annotations

from collections.abc import Sequence

from drivers import io_node_protocol as p
from drivers.io_node_can import HEARTBEAT, IMU, PIVOTS, STATUS, IoNodeClient, IoNodeError

from .errors import BusError, CorruptData, DeviceFault, DeviceTimeout, HalError
from .interfaces import (
    AmplifierLimits,
    AmplifierStatus,
    BrakeAmplifiers,
    Clock,
    EncoderBank,
    EncoderSample,
    GripSample,
    GripSwitch,
    Imu,
    ImuSample,
    LifecycleState,
    ResetButton,
    ResetSample,
    Transport,
)


def _hal_error(role: str, exc: IoNodeError) -> HalError:
    if exc.kind == "bus":
        return BusError(role, str(exc))
    if exc.kind == "corrupt":
        return CorruptData(role, str(exc))
    if exc.kind == "config":
        return DeviceFault(role, str(exc))
    return DeviceTimeout(role, str(exc))


class IoNodeTransport(Transport):
    """The CAN I/O node's bus, polled once per cycle by :meth:`RobotIO.read` before the
    encoder bank and the brake amplifiers read the frames it decoded. The clock converts
    the bus's receive timestamps into its own base (:meth:`Clock.bus_time_offset_s`)."""

    role = "io_node"

    def __init__(self, client: IoNodeClient, clock: Clock) -> None:
        self.client = client
        self.clock = clock

    def poll(self, now_s: float) -> None:
        try:
            self.client.poll(now_s, self.clock.bus_time_offset_s())
        except IoNodeError as exc:
            raise _hal_error(self.role, exc) from None


class CanEncoderBank(EncoderBank):
    """Counts from ENCODER_WHEELS / ENCODER_PIVOTS (16-bit, wrapping), latched at the node's
    tick: the sample's time is the tick in host time and its spacing the ticks' (see
    :class:`drivers.io_node_can.IoNodeClient`). Any frame the driver refused (length, E2E
    CRC, out of order, another sender) is a ``CorruptData`` here, reported once."""

    def __init__(self, client: IoNodeClient, clock: Clock, wheel_counts_per_rev: int,
                 pivot_counts_per_rev: int, max_age_s: float) -> None:
        super().__init__(2, wheel_counts_per_rev, pivot_counts_per_rev, p.COUNTER_BITS, max_age_s)
        self.client = client
        self.clock = clock
        self._rejected_seen = 0

    def diagnostics(self) -> dict[str, object]:
        c = self.client
        return {**c.counters, "bus_state": c.bus_state.name,
                "node_state": c.heartbeat[0], "node_watchdog_trips": c.heartbeat[2],
                "node_sequence_gaps": c.heartbeat[3]}

    def _read(self, sample: EncoderSample) -> None:
        # the frames were taken by IoNodeTransport.poll earlier in this cycle
        client = self.client
        if client.rejected != self._rejected_seen:
            self._rejected_seen = client.rejected
            raise CorruptData(self.role, f"{client.rejection} ({client.rejected} frame(s) "
                                         "refused so far)")
        tick = client.encoder_tick
        if tick < 0:
            raise DeviceTimeout(self.role, "no encoder frames from the I/O node yet")
        status = client.encoder_status | client.pivot_status | client.encoder_status_seen
        if status:
            raise DeviceFault(self.role, "the I/O node reports "
                              + ", ".join(name for bit, name in (
                                  (p.ENCODER_STATUS_ILLEGAL_TRANSITION, "counts lost"),
                                  (p.ENCODER_STATUS_SIGNAL_LOST, "a channel lost"))
                                  if status & bit)
                              + f" (wheel status 0x{client.encoder_status:02x}, pivot status "
                                f"0x{client.pivot_status:02x})")
        sample.wheel_counts[0], sample.wheel_counts[1] = client.wheel_counts
        sample.pivot_counts[0], sample.pivot_counts[1] = client.pivot_counts
        # as old as its older half: pivot frames that stop coming age the sample too
        sample.timestamp_s = client.host_time(tick)
        sample.source_time_s = tick * p.TICK_S
        sample.sequence = tick


def _pivot_tick(client: IoNodeClient, role: str, what: str) -> int:
    """The newest ENCODER_PIVOTS' tick, which the node's handle inputs are latched at."""
    tick = client.ticks[PIVOTS]
    if tick < 0:
        raise DeviceTimeout(role, f"no pivot frames (which carry {what}) from the I/O node yet")
    return tick


class CanImu(Imu):
    """The I/O node's IMU from IMU_MOTION (250 Hz, its own E2E CRC and tick): the sample's
    time is its tick in host time, its sequence the tick."""

    def __init__(self, client: IoNodeClient, max_age_s: float) -> None:
        # the wire's full scale is a saturated part (or a NaN packed at it): beyond the range
        super().__init__(max_age_s, max_rate_rad_s=0x7FFE * p.GYRO_LSB_RAD_S,
                         max_accel_m_s2=0x7FFE * p.ACCEL_LSB_M_S2)
        self.client = client

    def _read(self, sample: ImuSample) -> None:
        client = self.client
        tick = client.ticks[IMU]
        if tick < 0:
            raise DeviceTimeout(self.role, "no IMU frames from the I/O node yet")
        g, ax, ay = client.imu
        sample.gyro_z_rad_s = g
        sample.accel_m_s2[0] = ax
        sample.accel_m_s2[1] = ay
        sample.timestamp_s = client.host_time(tick)
        sample.sequence = tick


class CanGripSwitch(GripSwitch):
    """The handle's grip switch as the I/O node latches it with the pivot counts (the two
    channels in ENCODER_PIVOTS' status byte, under its E2E CRC): as fresh as those."""

    def __init__(self, client: IoNodeClient, max_age_s: float) -> None:
        super().__init__(max_age_s)
        self.client = client

    def _read(self, sample: GripSample) -> None:
        client = self.client
        tick = _pivot_tick(client, self.role, "the grip switch")
        if client.grip_released_seen:
            # any frame of this poll that said released (or alike) wins over the newest
            sample.channel_a = client.grip_released_a
            sample.channel_b = client.grip_released_b
        else:
            sample.channel_a = client.grip_a
            sample.channel_b = client.grip_b
        sample.timestamp_s = client.host_time(tick)


class CanResetButton(ResetButton):
    """The I/O node's reset button, in ENCODER_PIVOTS' status byte (bit 6)."""

    def __init__(self, client: IoNodeClient, max_age_s: float) -> None:
        super().__init__(max_age_s)
        self.client = client

    def _read(self, sample: ResetSample) -> None:
        client = self.client
        tick = _pivot_tick(client, self.role, "the reset button")
        sample.pressed = client.reset_pressed
        sample.timestamp_s = client.host_time(tick)


class CanBrakeAmplifiers(BrakeAmplifiers):
    """Setpoints as BRAKE_SETPOINT (which feeds the node's watchdog); readback and fault
    bits from BRAKE_STATUS, polled with the encoders each cycle.

    With ``node_config = (watchdog_ms, clock)``, ``configure`` first sends NODE_CONFIG and
    waits, through the injected clock, up to ``CONFIG_ACK_TIMEOUT_S`` for the node's
    NODE_CONFIG_ACK echoing the same watchdog timeout and safe current: the robot must not
    run on a node whose watchdog is not the one the safety case assumes."""

    CONFIG_ACK_TIMEOUT_S = 0.1
    # BRAKE_STATUS frames in a row that may say "safe" while we send setpoints (the node
    # answers a setpoint in its next 1 ms cycle) before it counts as not taking them
    SAFE_GRACE_READS = 10
    # the heartbeat comes each 100 ticks: two and a half periods without one is a fault
    HEARTBEAT_TIMEOUT_S = 0.25

    def __init__(self, client: IoNodeClient, limits: AmplifierLimits,
                 node_config: tuple[int, Clock] | None = None,
                 status_max_age_s: float | None = None) -> None:
        super().__init__(2, limits, status_max_age_s)
        self.client = client
        self.node_config = node_config
        self._safe_reads = 0
        self._first_status_tick = -1
        self._node_up = False
        self._gaps_base = -1

    def _on_configure(self) -> None:
        self._safe_reads = 0
        self._first_status_tick = -1
        self._node_up = False
        self._gaps_base = -1
        if self.node_config is not None:
            watchdog_ms, clock = self.node_config
            safe_a = self.limits.safe_current_a
            client = self.client
            def acknowledged() -> bool:
                client.poll(clock.now())
                return client.check_config_ack(watchdog_ms, safe_a)
            try:
                client.send_config(watchdog_ms, safe_a)
                if not clock.wait_until(acknowledged, self.CONFIG_ACK_TIMEOUT_S):
                    raise DeviceTimeout(self.role, f"no NODE_CONFIG_ACK from the I/O node within "
                                                   f"{self.CONFIG_ACK_TIMEOUT_S * 1000:.0f} ms")
            except IoNodeError as exc:
                raise _hal_error(self.role, exc) from None
        super()._on_configure()

    def _write(self, currents_a: Sequence[float]) -> None:
        try:
            self.client.send_setpoints(currents_a[0], currents_a[1], True)
        except IoNodeError as exc:
            raise _hal_error(self.role, exc) from None

    def _read(self, status: AmplifierStatus) -> None:
        c = self.client
        status.current_a[0], status.current_a[1] = c.currents_a
        status.fault_bits[0], status.fault_bits[1] = c.faults
        # every fault bit of every status frame this poll, not just the newest frame's
        if c.faults_seen and not (c.faults[0] or c.faults[1]):
            status.fault_bits[0] = status.fault_bits[1] = c.faults_seen
        # a node-level fault, from any status frame or from the heartbeat (the node's own
        # report of its state, every 100 ms), or fault bits in the heartbeat
        if (c.node_fault_seen or c.node_state == p.NODE_FAULT or c.heartbeat[0] == p.NODE_FAULT
                or c.heartbeat[1]) and not (status.fault_bits[0] or status.fault_bits[1]):
            # (an amplifier's own fault bits are reported by the shared read, naming it)
            raise DeviceFault(self.role, f"the I/O node reports a fault (state "
                                         f"{c.heartbeat[0]}, fault bits 0x{c.heartbeat[1]:02x})")
        # a node that is back in BOOT after it was up has restarted: its watchdog and safe
        # current are the factory's again, its counters began anew
        # (a restart also sends its ticks back to 0, which the driver refuses as out of
        # order or as a jump; this catches the restart whose ticks happen to fit)
        if c.node_state != p.NODE_BOOT:
            self._node_up = True
        elif self._node_up:
            raise DeviceFault(self.role, "the I/O node restarted (it reports BOOT again)")
        # setpoints out of sequence at the node (its heartbeat counts them since our
        # NODE_CONFIG reset the count): someone else's setpoints reach it, even if their
        # frames never reach us
        gaps = c.heartbeat[3]
        if c.ticks[HEARTBEAT] >= 0 and self._state is LifecycleState.ACTIVE:
            if self._gaps_base < 0:
                self._gaps_base = gaps
            elif gaps > self._gaps_base:
                raise DeviceFault(self.role, f"the I/O node saw {gaps - self._gaps_base} "
                                             "setpoint(s) out of our sequence: another sender "
                                             "on the bus")
        status.timestamp_s = c.status_time_s
        # the heartbeat must keep coming: measured in node ticks against the status frames
        status_tick = c.ticks[STATUS]
        beat_tick = c.ticks[HEARTBEAT]
        if status_tick >= 0:
            if self._first_status_tick < 0:
                self._first_status_tick = status_tick
            since = status_tick - (beat_tick if beat_tick >= 0 else self._first_status_tick)
            if since * p.TICK_S > self.HEARTBEAT_TIMEOUT_S:
                raise DeviceTimeout(self.role, f"no heartbeat from the I/O node for "
                                               f"{since * p.TICK_S * 1e3:.0f} ms of its ticks "
                                               f"(limit {self.HEARTBEAT_TIMEOUT_S * 1e3:.0f})")
        # the node in its own safe hold while we send setpoints: they do not reach it (bad
        # CRC on the wire, its watchdog tripped): we are not steering, whatever we send
        self._safe_reads = self._safe_reads + 1 if c.node_state == p.NODE_SAFE else 0
        if self._safe_reads > self.SAFE_GRACE_READS:
            raise DeviceFault(self.role, f"the I/O node is in its own safe hold: our setpoints "
                                         f"do not reach it (node: {c.heartbeat[2]} watchdog "
                                         "trips so far)")
