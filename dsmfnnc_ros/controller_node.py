"""
The ``controller`` executable: lifecycle node ``dsmfnnc_controller`` (wiring only).

Parameters: ``dsmfnnc_ros.params.controller`` (``CONTROLLER_PARAMS`` for the law and the loop,
``NODE_PARAMS`` for the node).  The loop itself is the ROS-free ``ControlLoop``
(``dsmfnnc_ros.control.loop``), the same object the offline simulator steps: this node feeds it the
joint states (matched by name, stamped) and the drive state, ticks it at ``rate_hz`` and publishes what
it returns - one Float64MultiArray ``[force_N]`` on ``command_topic`` per tick, ``~/signals`` when due,
and ``/diagnostics`` with its counters.  0 N on deactivate, on SIGINT/SIGTERM and on an unexpected
exception before the process exits.  See docs/ros_nodes.md.

Time: the loop timer, dt and the arrival time used for staleness come from one clock, chosen at
configure and at activate: the node's ROS clock when ``use_sim_time`` is true (so a paused or slowed
simulation does not make states look stale), the steady clock otherwise.  A state's ``header.stamp``
(ROS time) is mapped onto that clock by its age on the ROS clock.

Parameter changes are checked as a whole: while unconfigured, or when a ``reconfigure`` parameter
changes, the merged set (current + pending + new) must build a controller; when configured, live
changes go through the running core's ``set_gains``.  Either way a refusal carries the core's reason.
"""
from __future__ import annotations

import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension

from .cdr import force_command_cdr, force_command_matches_rclpy
from .control import build_controller, make_model
from .control.base import SIGNAL_NAMES
from .control.loop import ControlLoop, CORE_ERROR, FRESH_AGAIN, LoopConfig, NONFINITE_OUTPUT, NONFINITE_SIGNALS, STALE
from .control.model import DESIGNED
from .controller_services import ControllerDiagnostics, ControllerServices, locked
from .drive_status import DriveStatusWatch
from .loop_thread import StateTriggeredLoop, SubscriptionWaiter
from .node_common import (arrival_on, clock_offset_ns, declare_from_schema, drained_group, latched_qos, LogThrottle,
                          LoopStats, pin_process, run, StartupError, take_waiting, validate_changes)
from .params import ALL_SPECS, CONTROLLER_PARAMS, CONTROLLER_SPECS, NODE_PARAMS, ParamError
from .sim_clock_loop import SimClockLoop

NODE_NAME = 'dsmfnnc_controller'

#: lifecycle state after each of our transition callbacks succeeded
_AFTER = {'configure': 'inactive', 'activate': 'active', 'deactivate': 'inactive', 'cleanup': 'unconfigured',
          'shutdown': 'finalized', 'error': 'unconfigured'}
_THROTTLE_S = 1.0


def _steady_ns() -> int:
    return time.monotonic_ns()


def build_core(values):
    """
    Build the law and its model (``model_plant`` with its ``model_params``) from a full set of values.

    Raises ParamError / ValueError with the core's reason if the combination is inconsistent (e.g. k_hat_init_n >
    k_hat_max_n, state_timeout_s shorter than two periods).  Returns (controller, model).
    """
    gains = {k: v for k, v in values.items() if k in CONTROLLER_SPECS}
    model = make_model(gains)
    LoopConfig.from_values(values).check()
    return build_controller(gains, model=model), model


class ControllerNode(ControllerServices, ControllerDiagnostics, LifecycleNode):
    """
    The ``controller`` executable's node (``dsmfnnc_controller``).

    ``state_feed`` / ``command_sink``: run inside another node's process (``can_controller``): the joint states
    come from ``state_feed`` (an ``inprocess.InProcessQueue``) instead of ``/joint_states``, and every force
    published is also handed to ``command_sink(force_n)``; steady clock only (``use_sim_time`` is refused).
    """

    def __init__(self, state_feed=None, command_sink=None, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._state_feed = state_feed
        self._command_sink = command_sink
        values, errors = declare_from_schema(self, CONTROLLER_PARAMS + NODE_PARAMS)
        if errors:
            raise StartupError('dsmfnnc_controller: invalid parameters, not starting:\n  ' + '\n  '.join(errors))
        try:
            build_core(values)
        except ValueError as exc:     # ParamError is a ValueError
            raise StartupError(f'dsmfnnc_controller: invalid parameters, not starting:\n  {exc}') from None
        self._values = values                       # last valid value of every param
        self._pending: dict[str, object] = {}       # 'reconfigure' changes waiting for configure
        self.lifecycle_state = 'unconfigured'
        self.loop: ControlLoop | None = None
        self._cmd_pub = self._sig_pub = self._js_sub = self._act_sub = None
        self._drive_watch: DriveStatusWatch | None = None   # a matched, silent drive status: 'not yet on'
        self._loop_thread: StateTriggeredLoop | SimClockLoop | None = None   # on the steady or the ROS clock
        self._state_source = None                   # what it waits on and takes from: the subscription's or a feed
        self._lock = threading.RLock()              # the loop thread's step vs. the executor's callbacks
        self._drained = drained_group()
        self._active = False
        self._switching = False                     # ~/switch_parameters setting the values it switched to
        self._scheduling = 'normal'                 # of the loop's thread: 'normal' or 'SCHED_FIFO <priority>'
        self._scheduling_said = False               # logged once, then on every change
        self._fallbacks_reported = (None, 0)        # (estimator, its fallbacks) at the last diagnostics report
        self._throttle = LogThrottle(_THROTTLE_S)   # repeatable warnings and errors of the loop
        self._clock_ns = _steady_ns                 # loop clock: steady, or the ROS clock with use_sim_time
        self._clock_is_ros = False
        self._published = dict.fromkeys(('commands_published', 'zero_commands_published'), 0)
        self._stats = LoopStats(1.0 / values['rate_hz'])
        self._cmd_msg = Float64MultiArray()
        self._cmd_raw = force_command_matches_rclpy()  # the command serialised by hand (dsmfnnc_ros.cdr)
        self._sig_msg = Float64MultiArray()
        # one dimension per signal, labelled in order, size 1: data[i] is the signal named by dim[i]
        self._sig_msg.layout.dim = [MultiArrayDimension(label=name, size=1, stride=1) for name in SIGNAL_NAMES]

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_timer = None
        self._make_diag_timer()
        self._create_services()
        self.get_logger().info(f"law {values['law']} at {values['rate_hz']:g} Hz on {values['command_topic']}; "
                               f"autostart {values['autostart']}")
        if values['autostart'] and self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            self.trigger_activate()

    # -- lifecycle ------------------------------------------------------------------------------------
    def _LifecycleNodeMixin__on_change_state(self, request, response):
        """
        Serve the ``~/change_state`` service (rclpy's own callback, by its mangled name).

        A transition id that is not valid from the current state makes rclpy raise RCLError out of the executor, which
        would end the process; here it is refused (success false) and the node keeps running.
        """
        try:
            return super()._LifecycleNodeMixin__on_change_state(request, response)
        except RCLError as exc:
            self.get_logger().warning(f'lifecycle transition id {request.transition.id} '
                                      f'({request.transition.label or "no label"}) refused in state '
                                      f'{self.lifecycle_state}: {exc}'.replace('\n', ' '))
            response.success = False
            return response

    def _transition_done(self, name: str) -> TransitionCallbackReturn:
        self.lifecycle_state = _AFTER[name]
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        merged = {**self._values, **self._pending}
        try:
            loop = self._build_loop(merged)
        except (ParamError, ValueError) as exc:
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        try:
            self.loop = loop
            self._cmd_pub = self.create_publisher(Float64MultiArray, merged['command_topic'], 10)
            self._sig_pub = self.create_publisher(Float64MultiArray, '~/signals', 10)
            self._select_clock()
            if merged['actuator_enabled_topic']:
                self._act_sub = self.create_subscription(Bool, merged['actuator_enabled_topic'],
                                                         self._on_actuator_state, latched_qos())
                self._drive_watch = DriveStatusWatch(self._act_sub, self.loop, self.get_logger(),
                                                     merged['actuator_enabled_topic'])
        except Exception as exc:  # noqa: BLE001 - whatever failed, nothing half-built stays behind
            self._teardown()
            self.get_logger().error(f'configure failed: {type(exc).__name__}: {exc}')
            return TransitionCallbackReturn.FAILURE
        # the pending values are applied only once they built a controller and its wiring
        applied = sorted(self._pending)
        self._values = merged
        self._pending = {}
        self._make_diag_timer()                # diagnostics_period_s applies at (re)configure
        if applied:
            self.get_logger().info(f'configure applied pending parameters: {", ".join(applied)}')
        return self._transition_done('configure')

    def _build_loop(self, merged: dict) -> ControlLoop:
        """
        Build the law, its model and the loop around them from a full set of values (ParamError / ValueError).

        The FNN weights of ``weights_file`` are loaded when the file exists (a bad file: said, a cold start).
        Pure but for that file: the live switch (``~/switch_parameters``) builds beside the running loop.
        """
        ctrl, model = build_core(merged)
        wf = merged['weights_file']
        if wf and os.path.exists(wf) and hasattr(ctrl, 'load_weights'):
            try:
                ctrl.load_weights(wf)
                self.get_logger().info(f'warm start: FNN weights loaded from {wf}')
            except Exception as exc:  # noqa: BLE001 - a bad file is reported, the cold start goes on
                self.get_logger().error(f'weights_file {wf}: not loaded ({exc}); cold start')
        return ControlLoop(ctrl, LoopConfig.from_values(merged), model.joints)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = True
        self.loop.resume()                     # no s1 derivative across the inactive gap
        self._make_timer()
        self.get_logger().info('active: control loop running')
        return self._transition_done('activate')

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        self.get_logger().info('inactive: published 0 N, control loop stopped')
        return self._transition_done('deactivate')

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return self._transition_done('cleanup')

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        self._teardown()
        return self._transition_done('shutdown')

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Handle a transition callback that raised: 0 N, tear down what configure built, back to unconfigured."""
        self.get_logger().error(f'error during a transition from {state.label}: publishing 0 N and tearing '
                                'down; configure again to resume')
        self._stop_loop()
        self._teardown()
        return self._transition_done('error')

    def _stop_loop(self) -> None:
        self._stop_loop_runner()                    # (a tick waiting for its state is not run any more)
        if self.loop is not None and self.loop.stop_excitation('the control loop stopped'):
            self.get_logger().info(f'excitation {self.loop.excitation_last}')
        if self._active:
            self._publish_force(0.0)
        self._active = False

    def _teardown(self) -> None:
        for ent, destroy in ((self._js_sub, self.destroy_subscription), (self._act_sub, self.destroy_subscription),
                             (self._cmd_pub, self.destroy_publisher), (self._sig_pub, self.destroy_publisher)):
            if ent is not None:
                destroy(ent)
        self._js_sub = self._act_sub = self._cmd_pub = self._sig_pub = self._drive_watch = None
        self.loop = None

    def on_exit(self, executor) -> None:
        """SIGINT/SIGTERM: 0 N on the wire, give DDS a moment to deliver it, then return."""
        self._stop_loop_runner()
        if self._cmd_pub is not None:
            for _ in range(3):
                self._publish_force(0.0)
                time.sleep(0.02)
            if executor is not None:
                executor.spin_once(timeout_sec=0.05)
            time.sleep(0.1)
            self.get_logger().info('published 0 N before exit')

    def destroy_node(self):
        """Stop the loop thread before the entities it waits on are destroyed."""
        if hasattr(self, '_loop_thread'):          # not a node whose __init__ refused its parameters
            self._stop_loop_runner()
        return super().destroy_node()

    # -- wiring: clock, topics, timer -------------------------------------------------------------------
    def _select_clock(self) -> None:
        """
        Select the loop's clock: the node's ROS clock with use_sim_time, the steady clock otherwise.

        A state received on the other clock cannot be aged on this one, so it is dropped on a change.  The joint
        states are taken by the loop's thread, never by the executor (no executor wake per 1 kHz message).
        """
        use_ros = bool(self.get_parameter('use_sim_time').value)
        if use_ros != self._clock_is_ros and self.loop is not None:
            self.loop.forget_state()
        self._clock_is_ros = use_ros
        if self._state_feed is not None:
            if use_ros:
                raise ValueError('use_sim_time: the in-process loop (can_controller) runs on the steady clock only')
        elif self.loop is not None and self._js_sub is None:
            self._js_sub = self.create_subscription(JointState, '/joint_states', lambda msg: None,
                                                    qos_profile_sensor_data, callback_group=self._drained)
        if use_ros:
            ros_clock = self.get_clock()
            self._clock_ns = lambda: ros_clock.now().nanoseconds
        else:
            self._clock_ns = _steady_ns

    def _make_diag_timer(self) -> None:
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
        self._diag_timer = self.create_timer(self._values['diagnostics_period_s'], self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _make_timer(self) -> None:
        """
        Start the loop's thread: on the steady clock a ``StateTriggeredLoop``, on the ROS clock a ``SimClockLoop``.

        The first steps on the arrival of the state of its tick, the second on /clock (a lockstep tick waits for the
        state of its time); neither wakes the executor.  A rate change while running applies at the thread's next
        tick (both read the period each tick).
        """
        period = 1.0 / self._values['rate_hz']
        self._stats.set_period(period)
        if self._loop_thread is not None:
            return                                  # running: the thread reads the new period itself
        self._select_clock()
        self._stats.rate_on_tick_clock = self._clock_is_ros
        # the loop's thread below inherits it
        pin_process(self.get_logger(), self._values['cpu_affinity'], self.get_fully_qualified_name())
        if self._clock_is_ros:
            self._loop_thread = SimClockLoop(
                self, self._js_sub, lambda: int(1e9 / self._values['rate_hz']), self._take_joint_states_sim,
                self._tick, self._lock, lambda: self.loop.state_stamp_ns,
                lambda: self._values['lockstep_state_wait_s'], on_error=self._on_loop_thread_error).start()
            ignored = ' (realtime_priority ignored: sim time is not real time)' \
                if self._values['realtime_priority'] else ''
            self.get_logger().info(f'control loop thread on /clock (use_sim_time): normal scheduling{ignored}')
            self._scheduling, self._scheduling_said = 'normal', True
            return
        self._state_source = (self._state_feed if self._state_feed is not None
                              else SubscriptionWaiter(self, self._js_sub))
        self._loop_thread = StateTriggeredLoop(
            self, self._js_sub, lambda: int(1e9 / self._values['rate_hz']), self._take_joint_states, self._tick,
            self._lock, priority=self._values['realtime_priority'], on_scheduling=self._on_loop_scheduling,
            on_error=self._on_loop_thread_error, on_stepped=self._stats.stepped, waiter=self._state_source).start()

    def _stop_loop_runner(self) -> None:
        """Stop the loop's thread (a step in progress completes first)."""
        if self._loop_thread is not None:
            self._loop_thread.stop()
            self._loop_thread = None

    def _on_loop_scheduling(self, scheduling: str, refused: bool) -> None:
        """From the loop thread as it starts: the scheduling it got (realtime_priority), or why not."""
        if refused:
            self.get_logger().warning(f'realtime_priority: {scheduling}; the loop runs with normal scheduling')
            scheduling = 'normal'
        elif scheduling != self._scheduling or not self._scheduling_said:
            self.get_logger().info(f'control loop thread: {scheduling} scheduling')
        self._scheduling = scheduling
        self._scheduling_said = True

    def _on_loop_thread_error(self, exc: BaseException) -> None:
        """Leave the process (as after a failed executor callback, run()) when a step raised on the loop thread."""
        self.done = True
        self.exit_code = 1
        self.get_logger().fatal(f'control loop thread failed: {type(exc).__name__}: {exc}; publishing 0 N and '
                                'exiting')

    @locked
    def _on_actuator_state(self, msg: Bool) -> None:
        change = self.loop.set_actuator_enabled(msg.data)
        if change == 'first_off':                  # at start the drive waits for our commands
            self.get_logger().info('the drive is not enabled (yet): adaptation held until it is')
        elif change == 'off':
            self.get_logger().warning('the drive reports it does not apply the force: adaptation held')
        elif change == 'on':
            self.get_logger().info('the drive applies the force: adaptation running')

    def _take_joint_states_sim(self, now: int) -> int:
        """Take the joint states that arrived (ROS clock ``now``, the sim's): stamps as they are, arrival ``now``."""
        taken = 0
        if self._drive_watch is not None:
            self._drive_watch.poll(now)
        for msg, _received in take_waiting(self._js_sub):
            stamp = msg.header.stamp
            self._measure(msg, stamp.sec * 1_000_000_000 + stamp.nanosec, now)
            taken += 1
        return taken

    def _take_joint_states(self, now: int) -> int:
        """
        Take at the tick (steady clock ``now``) the joint states that arrived since the last one, oldest first.

        Each stamp and middleware receive time (system clock) is carried over to the steady clock by the offset
        between the two clocks read at one instant, so staleness and the estimator see what they would have seen
        had it been taken on arrival, however long the take itself was held up.  Returns how many it took (the loop
        thread tells a source at its rate from a faster one by it).
        """
        offset = clock_offset_ns()
        mono = time.monotonic_ns
        taken = 0
        if self._drive_watch is not None:
            self._drive_watch.poll(now)
        for msg, received_ns in self._state_source.take():
            stamp = msg.header.stamp
            stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec - offset
            self._measure(msg, stamp_ns, arrival_on(mono(), offset, received_ns))
            taken += 1
        return taken

    def _measure(self, msg: JointState, stamp_ns: int, now: int) -> None:
        why = self.loop.measure(msg.name, msg.position, msg.velocity, stamp_ns, now)
        if why and (suffix := self._throttle.due('rejected')) is not None:
            stamp = msg.header.stamp
            hint = ''
            if why == 'implausible':
                hint = f", limits {self._values['state_abs_limits']}"
            elif why in ('old_stamp', 'future_stamp'):
                hint = (f', stamp {stamp.sec}.{stamp.nanosec:09d} is {(now - stamp_ns) * 1e-9:+.3f} s old '
                        '(a source without synchronised clock or stamps: state_stamp_check false)')
            self.get_logger().warning(f'joint state rejected ({why}); names {list(msg.name)}{hint}{suffix}')

    def _tick(self, now: int) -> None:
        self._stats.tick(now)
        t0 = time.perf_counter_ns()
        out = self.loop.tick(now)
        self._stats.computed(time.perf_counter_ns() - t0)
        self._publish_force(out.force_n)
        if out.signals_due:
            self._sig_msg.data = self.loop.controller.signals.tolist()
            self._sig_pub.publish(self._sig_msg)
        if out.event:
            self._log_event(out.event, out.detail)
        if out.excitation_stopped:
            self.get_logger().info(f'excitation {self.loop.excitation_last}')

    def _log_event(self, event: str, detail: str) -> None:
        """Log a loop event; the repeatable ones at most once per _THROTTLE_S each (one severity per call site)."""
        log = self.get_logger()
        if event == STALE:
            log.error(detail)
        elif event == FRESH_AGAIN:
            log.info('joint state fresh again: control resumed')
        elif event in (CORE_ERROR, NONFINITE_OUTPUT, NONFINITE_SIGNALS):
            if (suffix := self._throttle.due(event)) is not None:
                log.error(detail + suffix)

    def _publish_force(self, u: float) -> None:
        if self._cmd_pub is None:
            return
        if self._command_sink is not None:          # in-process first: the drive's frame before the topic
            self._command_sink(u)
        if self._cmd_raw:
            self._cmd_pub.publish(force_command_cdr(u))
        else:
            self._cmd_msg.data = [u]
            self._cmd_pub.publish(self._cmd_msg)
        self._published['commands_published'] += 1
        if u == 0.0:
            self._published['zero_commands_published'] += 1

    # -- parameters -----------------------------------------------------------------------------------
    @locked
    def _on_set_parameters(self, params) -> SetParametersResult:
        values, reason = validate_changes(self, params, ALL_SPECS)
        if self._switching:                          # ~/switch_parameters: checked and built already
            return SetParametersResult(successful=True)
        sim_time = next((p.value for p in params if p.name == 'use_sim_time'), None)
        if values is not None and sim_time is not None and self._loop_thread is not None \
                and bool(sim_time) != self._clock_is_ros:
            # (this callback runs before rclpy's TimeSource, which would drop the /clock subscription under the loop)
            values, reason = None, ('use_sim_time: the loop runs on the clock chosen at activate; deactivate, set '
                                    'it, activate')
        if values is None:
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        if values is not None:
            after = {**self._values, **self._pending, **values}
            designed = sorted(k for k in values if k in DESIGNED + ('phi_z', 'main_pair'))
            if after['surface_design'] == 'model' and designed and self.loop is not None:   # (unconfigured: taken)
                values, reason = None, (f'{", ".join(designed)}: surface_design is model, the surfaces are designed '
                                        'at configure from model_params, sliding_poles_per_s, phi_z and main_pair; '
                                        'change them unconfigured, or set surface_design manual')
        if values is None:
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        reconf = {k: v for k, v in values.items() if ALL_SPECS[k].apply == 'reconfigure'}
        now = {k: v for k, v in values.items() if k not in reconf}
        gains = {k: v for k, v in now.items() if k in CONTROLLER_SPECS}
        try:
            if self.loop is None or reconf:
                # the whole set as the next configure will see it must build a controller
                build_core({**self._values, **self._pending, **values})
            config = estimator = None
            if self.loop is not None:
                config = LoopConfig.from_values({**self._values, **now})
                config.check()
                estimator = self.loop.prepare_estimator(config)      # refused here, not after accepting
            if gains and self.loop is not None:
                self.loop.controller.set_gains(gains)
        except ValueError as exc:          # ParamError is a ValueError
            self.get_logger().warning(f'parameter change refused: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        old_rate = self._values['rate_hz']
        self._values.update(now)
        self._pending.update(reconf)
        if self.loop is not None and now:
            self.loop.configure(config, estimator)
        running = self._loop_thread is not None
        if 'rate_hz' in now and now['rate_hz'] != old_rate and running:
            self._make_timer()
        msg = ''
        if reconf:
            msg = f'stored; {", ".join(sorted(reconf))} take{"s" if len(reconf) == 1 else ""} effect at the next ' \
                  'configure (deactivate, cleanup, configure, activate)'
            self.get_logger().info(f'parameters {msg}')
        if now:
            self.get_logger().info('parameters applied: ' + ', '.join(f'{k}={v}' for k, v in now.items()))
        return SetParametersResult(successful=True, reason=msg)


def main(args=None) -> int:
    code = run(ControllerNode, args)
    raise SystemExit(code)


if __name__ == '__main__':
    main()
