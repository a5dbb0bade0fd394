"""
The ``can_bridge`` executable: ROS 2 node ``seesaw_can_bridge`` (wiring only).

params (``dsmfnnc_ros.params.can_bridge.BRIDGE_PARAMS``) -> ``CanLink`` (transport) + ``FrameMap``
(protocol, from the DBC) -> topics:

* ``EncoderState`` -> ``/joint_states`` (cart and wedge joints, position + filtered velocity,
  ``header.stamp`` from the frame's timestamp mapped onto the host clock), published from the
  receive thread as each frame arrives (every ``publish_divider``-th frame);
* ``DriveStatus`` -> ``/diagnostics`` (with the bridge's counters);
* ``command_topic`` (Float64MultiArray ``[cart_force_N]``, sensor-data QoS) -> ``DriveCommand`` from a
  sender thread that waits on the command subscription itself (a wait set of its own, not the executor):
  a frame as each command arrives, keep-alive frames at ``command_rate_hz`` while none does, counter +1
  per frame; a command older than ``command_timeout_s`` -> force 0 / enable 0; SIGINT/SIGTERM ->
  ``shutdown_frames`` frames force 0 / enable 0 before the bus closes.

The receive and the sender thread are the hardware side of the control loop: both take ``realtime_priority``
(SCHED_FIFO, as the controller's loop thread), the executor (diagnostics, parameters, ~/rearm) keeps normal
scheduling.

After a latched drive fault: enable 0 until the drive reports it cleared, then enable 1 again by
itself (``auto_rearm`` true) or only after the ``~/rearm`` service (std_srvs/Trigger).  A gap between
two DriveCommand frames longer than ``tx_stall_warn_s`` is counted and logged (the process froze).

Bus errors never end the node: ``CanLink`` counts them and re-opens the bus.  Topics stay off Fast DDS's
shared-memory transport unless the user's own Fast DDS profile says otherwise (``dsmfnnc_ros.dds``).
"""
from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger

from .bridge_core import CommandGate, EncoderPipeline
from .frames import (DRIVE_ENABLED, DRIVE_FAULT, DRIVE_STATE_NAMES, DriveStatus, EncoderSample, FAULT_NAMES, FrameMap,
                     FrameMapError, REJECT_REASONS, Rejected)
from .link import CanLink
from ..cdr import float64_array_values, JointStateCdr
from ..dds import describe as describe_dds
from ..inprocess import InProcessCommand, InProcessJointState
from ..loop_thread import SubscriptionWaiter
from ..node_common import (declare_from_schema, drained_group, latched_qos, LogThrottle, name_this_thread,
                           pin_process, process_cpus_text, run, set_loop_path_priority, set_realtime_priority,
                           shorten_gil_switch_interval, StartupError, take_waiting, validate_changes)
from ..params import ParamError
from ..params.can_bridge import BRIDGE_PARAMS, BRIDGE_SPECS
from ..params.can_common import check_consistency, parse_mapping

NODE_NAME = 'seesaw_can_bridge'
OK, WARN, ERROR, STALE = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE
STATUS_STALE_S = 0.25       # DriveStatus (100 Hz) older than this is not trusted for re-arming


class CanBridgeNode(Node):
    """
    The ``can_bridge`` executable's node (``seesaw_can_bridge``).

    ``state_sink`` / ``command_feed``: the hardware side of ``can_controller`` (both nodes in one process): each
    joint state is also handed to ``state_sink(msg)`` (an ``inprocess.InProcessJointState``) before it is
    published, and the force commands come from ``command_feed`` (an ``inprocess.InProcessQueue``) instead of
    ``command_topic``, which is then not subscribed (the controller publishes it for others to see); or, on the
    controller's own thread, through ``send_command_now`` (its frame sent there: no hand-over on the loop path).
    """

    def __init__(self, state_sink=None, command_feed=None, start_io: bool = True, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._state_sink = state_sink
        values, errors = declare_from_schema(self, BRIDGE_PARAMS)
        if not errors:
            try:
                check_consistency(values)
                self.frames = FrameMap(values)
                bus_kwargs = parse_mapping('bus_kwargs', values['bus_kwargs'])
            except (ParamError, FrameMapError) as exc:
                errors.append(str(exc))
        if errors:
            raise StartupError(f'{NODE_NAME}: invalid parameters, not starting:\n  ' + '\n  '.join(errors))
        self._values = values
        self._lock = threading.Lock()
        self._throttle = LogThrottle(1.0)          # repeatable warnings (a bad command stream)
        self.gate = CommandGate(values['command_timeout_s'], values['force_limit_n'],
                                self.frames.command_counter_modulus, auto_rearm=values['auto_rearm'])
        self.encoder = EncoderPipeline(values['velocity_bandwidth_hz'], values['velocity_reset_gap_s'],
                                       values['max_sample_age_s'])
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.counters = dict.fromkeys(('encoder_frames', 'status_frames', 'joint_states_published',
                                       'command_frames_sent', 'zero_frames_sent', 'command_send_failures',
                                       'status_counter_gaps', 'tx_stalls'), 0)
        self.tx_stall_max_s = 0.0
        self.drive: DriveStatus | None = None
        self.drive_rx_mono = 0.0
        self.encoder_rx_mono = 0.0
        self._encoder_count_window = 0
        self._divider_count = 0
        self._last_status_counter: int | None = None
        self._cart, self._wedge = values['cart_joint'], values['wedge_joint']

        self._js_msg = JointState()
        self._js_msg.name = [self._cart, self._wedge]
        self._js_cdr = JointStateCdr(self._js_msg.name)     # the 1 kHz message serialised by hand (dsmfnnc_ros.cdr)
        if not self._js_cdr.matches_rclpy():
            self.get_logger().warning("the hand-serialised JointState does not read back as rclpy's: "
                                      'publishing messages (slower)')
            self._js_cdr = None
        self._js_pub = self.create_publisher(JointState, values['joint_states_topic'], 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # whether the drive applies the force (fresh DriveStatus, state enabled): the controller holds its
        # adaptation while not (its param actuator_enabled_topic); latched, published on every change
        self._drive_enabled_pub = self.create_publisher(Bool, '~/drive_enabled', latched_qos())
        self._drive_enabled_sent: bool | None = None
        self._drive_enabled_lock = threading.Lock()   # updated from the receive and the command thread
        # (the command thread's frames, >= 2/3 command_rate_hz, turn it false once the status goes stale: no
        # executor timer waking for it)
        self._update_drive_enabled(time.monotonic())
        # taken by the sender thread itself (a wait set of its own), never by the executor
        if command_feed is None:
            self._cmd_sub = self.create_subscription(Float64MultiArray, values['command_topic'], lambda msg: None,
                                                     qos_profile_sensor_data, callback_group=drained_group())
            self._cmd_waiter = SubscriptionWaiter(self, self._cmd_sub)
        else:
            self._cmd_sub, self._cmd_waiter = None, command_feed
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_service(Trigger, '~/rearm', self._on_rearm)

        self._scheduling = {'can-rx': 'normal', 'can-command': 'normal'}   # of the loop path's threads
        self._rx_thread_id = None               # the receive thread whose scheduling is set (a new one per open)
        self.link = CanLink.from_params(values, bus_kwargs, self._on_frame, log=self._link_log)
        self._stop = threading.Event()
        self._send_period_max = 0.0
        # the DriveCommand frames' timing, shared by the command thread and send_command_now's caller: one sender
        # at a time (the link), each keeping the other's last frame (keep-alive, the two-frames-a-period bound)
        self._send_lock = threading.Lock()
        self._period_ns = int(1e9 / values['command_rate_hz'])
        self._last_frame_ns = self._last_command_frame_ns = 0
        self._sender = threading.Thread(target=self._send_loop, name='can-command', daemon=True)
        if start_io:
            self.start_io()
        self._diag_timer = self.create_timer(values['diagnostics_period_s'], self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._diag_window_start = time.monotonic()
        self.get_logger().info(
            f"{values['interface']}:{values['channel']} DBC {self.frames.dbc_path}; "
            f"{values['command_topic']} -> {self.frames.command.message.name} at {values['command_rate_hz']:g} Hz, "
            f"timeout {values['command_timeout_s']:g} s; auto_rearm {values['auto_rearm']}; "
            f'{describe_dds()}')

    def start_io(self) -> None:
        """
        Start the receive and the command thread (the constructor does, unless ``start_io`` is false).

        The executables start them from ``node_common.run`` once their nodes are built and spun once: a node being
        built, or an executor's first turn, beside them holds the GIL for tens of milliseconds (a 21-31 ms TX stall,
        or a stale first state, at start).
        """
        if self._sender.is_alive():
            return
        # the threads below inherit it
        pin_process(self.get_logger(), self._values['cpu_affinity'], self.get_fully_qualified_name())
        self.link.start()
        shorten_gil_switch_interval()           # a woken receive or command thread gets the GIL within 0.5 ms
        self._sender.start()

    # -- logging from the link thread -----------------------------------------------------------------
    def _link_log(self, level: int, text: str) -> None:
        # rclpy wants one severity per call site: one line per severity
        if level >= 30:
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    # -- ROS -> CAN (sender thread) ---------------------------------------------------------------------
    def _take_commands(self) -> int:
        """Take every force command waiting (subscription or in-process feed), oldest first, through the gate."""
        if self._cmd_sub is not None:       # taken raw, the value read in place (dsmfnnc_ros.cdr): no message built
            commands = (float64_array_values(raw) for raw, _received in take_waiting(self._cmd_sub, raw=True))
        else:
            commands = (msg.data for msg, _received in self._cmd_waiter.take())
        taken = 0
        for data in commands:
            self._accept(data)
            taken += 1
        return taken

    def _accept(self, data) -> None:
        with self._lock:
            why = self.gate.accept(data, time.monotonic())
        if why and (suffix := self._throttle.due('rejected')) is not None:
            self.get_logger().warning(f'force command rejected: {why}{suffix}')

    def _update_drive_enabled(self, now: float) -> None:
        enabled = self._drive_state_for_gate(now) == DRIVE_ENABLED
        if enabled != self._drive_enabled_sent:
            with self._drive_enabled_lock:
                if enabled == self._drive_enabled_sent:
                    return
                self._drive_enabled_sent = enabled
                self._drive_enabled_pub.publish(Bool(data=enabled))

    def _drive_state_for_gate(self, now: float):
        d = self.drive
        if d is None or now - self.drive_rx_mono > STATUS_STALE_S:
            return None
        return d.state

    def _send_loop(self) -> None:
        """
        Send a DriveCommand frame when a force command arrives, and keep-alive frames while none does.

        A command is sent the moment it is taken (at most one command frame per half period of ``command_rate_hz``:
        a flood of commands cannot flood the bus); with no frame for a period and a half (fresh commands) or a
        period (stale: force 0 / enable 0), a frame of the gate's present state goes out, so the drive's watchdog
        is fed and a stale command stream turns into force 0 / enable 0 within ``command_timeout_s`` + a period.
        The frames ``send_command_now`` sent on another thread count as this thread's own.
        """
        name_this_thread('can-command')
        self._report_scheduling('can-command', set_loop_path_priority(self._values['realtime_priority']))
        period_ns = self._period_ns
        min_gap_ns = period_ns // 2
        waiter = self._cmd_waiter
        mono = time.monotonic_ns
        while not self._stop.is_set():
            now = mono()
            fresh = self.gate.was_fresh
            keepalive_ns = self._last_frame_ns + (period_ns + period_ns // 2 if fresh else period_ns)
            command = False
            if now < keepalive_ns and waiter.wait(keepalive_ns - now):
                now = mono()
                if now - self._last_command_frame_ns < min_gap_ns:
                    waiter.sleep(self._last_command_frame_ns + min_gap_ns - now)
                if self._stop.is_set():
                    break
                command = True
            elif mono() < keepalive_ns:             # woken without a command (stop, or early)
                continue
            with self._send_lock:
                now = mono()
                if command and now - self._last_command_frame_ns < min_gap_ns:
                    continue                        # send_command_now sent one meanwhile: the gap again
                if command and self._take_commands():
                    self._last_command_frame_ns = now
                elif self._last_frame_ns and now < self._last_frame_ns + period_ns:
                    continue                        # a frame went out meanwhile (send_command_now): not due yet
                self._frame_now(now)
        set_loop_path_priority(0)

    def send_command_now(self, force_n: float) -> None:
        """
        Take a force command on the caller's thread and send its frame there (``can_controller``'s loop thread).

        The hand-over to the command thread was a third of the in-process path (frame in -> frame out: the command
        thread's wake p50 0.09 ms, p99 1.0 ms of 2.5 ms; bench/reaction.py --one-process).  Within half a period
        of the last command frame, or before the command thread runs, the command goes to it as before (the bound
        of two command frames a period; nothing sent before the link is up); a command sent here takes those still
        queued through the gate first (older), as the command thread takes all that wait for one frame.
        """
        if self._sender.is_alive() and not self._stop.is_set():
            now = time.monotonic_ns()
            with self._send_lock:
                if now - self._last_command_frame_ns >= self._period_ns // 2:
                    self._take_commands()           # those still queued are older: through the gate first
                    self._accept((force_n,))
                    self._frame_now(now)
                    self._last_command_frame_ns = now
                    return
        self._cmd_waiter.put(InProcessCommand(force_n))

    def _frame_now(self, now_ns: int) -> None:
        """
        Send the gate's frame for ``now_ns`` (steady clock, ns; under ``_send_lock``) and make it the last frame.

        The gap since the previous frame is the command period's maximum in diagnostics, and counted as a TX stall
        beyond ``tx_stall_warn_s``.
        """
        now = now_ns * 1e-9
        gap = (now_ns - self._last_frame_ns) * 1e-9 if self._last_frame_ns else 0.0
        self._last_frame_ns = now_ns
        self._send_period_max = max(self._send_period_max, gap)
        with self._lock:
            force, enable, counter = self.gate.next_frame(now, self._drive_state_for_gate(now))
        self._send_command(force, enable, counter)
        self._update_drive_enabled(now)
        if gap > self._values['tx_stall_warn_s']:
            # this thread (usually the whole process: GIL, scheduler) did not run for `gap`
            self.counters['tx_stalls'] += 1
            self.tx_stall_max_s = max(self.tx_stall_max_s, gap)
            self.get_logger().warning(f'command TX stalled: {gap * 1e3:.1f} ms without a DriveCommand frame '
                                      f'(ended at t_mono={now:.4f})')

    def _report_scheduling(self, thread: str, refused: str) -> None:
        if refused:
            if self._throttle.due('scheduling') is not None:
                self.get_logger().warning(f'realtime_priority: {refused}; the {thread} thread runs with normal '
                                          'scheduling')
            self._scheduling[thread] = 'normal'
        else:
            p = self._values['realtime_priority']
            self._scheduling[thread] = f'SCHED_FIFO {p}' if p else 'normal'

    def _send_command(self, force: float, enable: bool, counter: int) -> bool:
        ok = self.link.send(self.frames.encode_command(force, enable, counter))
        if ok:
            self.counters['command_frames_sent'] += 1
            if not enable:
                self.counters['zero_frames_sent'] += 1
        else:
            self.counters['command_send_failures'] += 1
        return ok

    # -- CAN -> ROS (receive thread) --------------------------------------------------------------------
    def _on_frame(self, msg, arrival: float) -> None:
        if self._rx_thread_id != threading.get_ident():         # the first frame on a (new) receive thread
            self._rx_thread_id = threading.get_ident()
            name_this_thread('can-rx')
            self._report_scheduling('can-rx', set_realtime_priority(self._values['realtime_priority']))
        d = self.frames.decode(msg)
        if isinstance(d, EncoderSample):
            self.counters['encoder_frames'] += 1
            self._encoder_count_window += 1
            self.encoder_rx_mono = time.monotonic()
            stamp, x, xd, th, thd = self.encoder.update(d, arrival)
            if self.encoder.is_late():
                return                          # an old sample is no current state (max_sample_age_s)
            self._divider_count += 1
            if self._divider_count >= self._values['publish_divider']:
                self._divider_count = 0
                sec = int(stamp)
                nanosec = min(999_999_999, int((stamp - sec) * 1e9))
                if self._state_sink is not None:    # the controller in this process first, then the topic
                    self._state_sink(InProcessJointState(self._js_msg.name, (x, th), (xd, thd), sec, nanosec))
                if self._js_cdr is not None:
                    self._js_pub.publish(self._js_cdr.pack(sec, nanosec, (x, th), (xd, thd)))
                else:
                    m = self._js_msg
                    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
                    m.position = [x, th]
                    m.velocity = [xd, thd]
                    self._js_pub.publish(m)
                self.counters['joint_states_published'] += 1
        elif isinstance(d, DriveStatus):
            self.counters['status_frames'] += 1
            if self._last_status_counter is not None:
                gap = (d.counter - self._last_status_counter) % self.frames.status_counter_modulus
                if gap != 1:
                    self.counters['status_counter_gaps'] += 1
            self._last_status_counter = d.counter
            prev = self.drive
            self.drive, self.drive_rx_mono = d, time.monotonic()
            self._update_drive_enabled(self.drive_rx_mono)
            if prev is None or prev.state != d.state:
                text = (f'drive {DRIVE_STATE_NAMES.get(d.state, d.state)} '
                        f'(fault {FAULT_NAMES.get(d.fault_code, d.fault_code)})')
                if d.state == DRIVE_FAULT:
                    self.get_logger().warning(text)
                else:
                    self.get_logger().info(text)
        elif isinstance(d, Rejected):
            self.rejected[d.reason] = self.rejected.get(d.reason, 0) + 1
        else:                                   # a DriveCommand on our input: another master on the bus?
            self.rejected['unexpected_frame'] += 1

    # -- services -----------------------------------------------------------------------------------------
    def _on_rearm(self, request, response):
        """~/rearm (std_srvs/Trigger): clear the bridge's fault latch (auto_rearm false)."""
        with self._lock:
            latched = self.gate.rearm_required
            response.message = self.gate.rearm()
            fresh = self.gate.fresh(time.monotonic())
        response.success = latched
        if latched and not fresh:
            response.message += ' (no fresh force command yet: still sending enable 0)'
        self.get_logger().info(f'~/rearm: {response.message}')
        return response

    # -- parameters ---------------------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        # 'restart' parameters are read-only: rclpy refuses a change of them before this callback
        values, reason = validate_changes(self, params, BRIDGE_SPECS)
        if values is None:
            return SetParametersResult(successful=False, reason=reason)
        merged = {**self._values, **values}
        try:
            check_consistency(merged)
        except ParamError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self._values = merged
            self.gate.timeout_s = merged['command_timeout_s']
            self.gate.force_limit_n = merged['force_limit_n']
            self.gate.auto_rearm = merged['auto_rearm']     # a fault already latched still needs ~/rearm
            self.encoder.max_age_s = merged['max_sample_age_s']
        return SetParametersResult(successful=True)

    # -- diagnostics --------------------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        span = max(1e-6, now - self._diag_window_start)
        self._diag_window_start = now
        enc_rate = self._encoder_count_window / span
        self._encoder_count_window = 0
        link = self.link.snapshot()
        with self._lock:
            fresh = self.gate.fresh(now)
            cmd_age = None if self.gate.received_t is None else now - self.gate.received_t
            gate_counters = dict(self.gate.counters)
            rearm_required = self.gate.rearm_required
        enc_age = now - self.encoder_rx_mono if self.encoder_rx_mono else None
        # what discovery found: a peer that never answers shows here as 0
        command_publishers = self._cmd_sub.get_publisher_count() if self._cmd_sub is not None else 1  # in-process
        b = DiagnosticStatus(name=f'{NODE_NAME}: can link',
                             hardware_id=f"{self._values['interface']}:{self._values['channel']}")
        if not link['up']:
            b.level, b.message = ERROR, f"bus down, re-opening ({link['last_error']})"
        elif enc_age is None or enc_age > self._values['encoder_timeout_s']:
            b.level, b.message = ERROR, 'no encoder frames'
        elif not fresh and command_publishers == 0:
            b.level, b.message = WARN, (f"no fresh force command, no publisher of {self._values['command_topic']} "
                                        'discovered: sending force 0 / enable 0')
        elif not fresh:
            b.level, b.message = WARN, 'no fresh force command: sending force 0 / enable 0'
        else:
            b.level, b.message = OK, 'bridging'
        kv = [('link_up', str(link['up'])), ('encoder_rate_hz', f'{enc_rate:.1f}'),
              ('encoder_age_ms', 'none' if enc_age is None else f'{enc_age * 1e3:.1f}'),
              ('encoder_sample_age_max_ms', f'{self.encoder.take_age_max() * 1e3:.1f}'),
              ('encoder_samples_late', str(self.encoder.late)),
              *((k, str(v)) for k, v in self.encoder.restart_counters().items()),
              ('command_age_ms', 'none' if cmd_age is None else f'{cmd_age * 1e3:.1f}'),
              ('command_fresh', str(fresh)), ('command_period_max_ms', f'{self._send_period_max * 1e3:.1f}'),
              ('tx_stall_max_ms', f'{self.tx_stall_max_s * 1e3:.1f}'), ('auto_rearm', str(self.gate.auto_rearm)),
              ('rearm_required', str(rearm_required)), ('command_publishers', str(command_publishers)),
              ('joint_state_subscribers', str(self._js_pub.get_subscription_count())),
              *((f'scheduling_{k.replace("-", "_")}', v) for k, v in self._scheduling.items()),
              ('cpu_affinity', process_cpus_text())]
        self._send_period_max = 0.0
        for key in ('rx_frames', 'tx_frames', 'tx_errors', 'tx_dropped_link_down', 'rx_errors', 'rx_framing_errors',
                    'rx_handler_errors', 'bus_error_frames', 'bus_off', 'rx_silence', 'link_losses', 'opens',
                    'open_failures', 'reconnects'):
            kv.append((key, str(link.get(key, 0))))
        kv.append(('last_bus_error', link['last_error']))
        kv += [(f'rejected_{k}', str(v)) for k, v in self.rejected.items()]
        kv += [(k, str(v)) for k, v in self.counters.items()]
        kv += [(k, str(v)) for k, v in gate_counters.items()]
        b.values = [KeyValue(key=k, value=v) for k, v in kv]

        d = self.drive
        dr = DiagnosticStatus(name=f'{NODE_NAME}: drive',
                              hardware_id=f"{self._values['interface']}:{self._values['channel']}")
        if rearm_required:
            dr.level, dr.message = ERROR, 'fault latched: sending enable 0 until ~/rearm is called'
        elif d is None or now - self.drive_rx_mono > STATUS_STALE_S:
            dr.level, dr.message = STALE, 'no DriveStatus'
        else:
            name = DRIVE_STATE_NAMES.get(d.state, str(d.state))
            if d.state == DRIVE_FAULT:
                dr.level, dr.message = ERROR, f'fault: {FAULT_NAMES.get(d.fault_code, d.fault_code)}'
            elif d.state == DRIVE_ENABLED or not fresh:
                dr.level, dr.message = OK, name
            else:
                dr.level, dr.message = WARN, f'{name} while commands are fresh'
        if d is not None:
            dr.values = [KeyValue(key='state', value=str(d.state)), KeyValue(key='fault_code', value=str(d.fault_code)),
                         KeyValue(key='current_a', value=f'{d.current_a:.3f}'),
                         KeyValue(key='counter', value=str(d.counter)),
                         KeyValue(key='status_age_ms', value=f'{(now - self.drive_rx_mono) * 1e3:.1f}')]
        arr = DiagnosticArray(status=[b, dr])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)

    # -- exit -----------------------------------------------------------------------------------------
    def on_exit(self, executor) -> None:
        """SIGINT/SIGTERM: stop the sender, then force 0 / enable 0 frames, then close the bus."""
        self._stop.set()
        self._cmd_waiter.wake()
        if self._sender.is_alive():
            self._sender.join(timeout=1.0)
        with self._lock:
            frames = [self.frames.encode_command(*self.gate.zero_frame())
                      for _ in range(self._values['shutdown_frames'])]
        up = self.link.is_up
        self.link.close(final_messages=tuple(frames))
        self.get_logger().info('sent force 0 / enable 0 and closed the bus' if up
                               else 'bus was down at exit: the drive watchdog disables the motor')

    def destroy_node(self):
        if not self._stop.is_set():
            self._stop.set()
            self._cmd_waiter.wake()
            if self._sender.is_alive():
                self._sender.join(timeout=1.0)
            self.link.close()
        return super().destroy_node()


def main(args=None) -> int:
    # run() applies dsmfnnc_ros.dds.apply_transport_defaults, and starts the I/O once the node is built and spun once
    code = run(lambda: CanBridgeNode(start_io=False), args)
    raise SystemExit(code)


if __name__ == '__main__':  # pragma: no cover
    main()
