"""The ``controller`` executable: lifecycle node ``dsmfnnc_controller`` (wiring only).

Parameters come from ``dsmfnnc_ros.params.CONTROLLER_PARAMS`` plus the node's own ``NODE_PARAMS``.
Each control tick (fixed rate ``rate_hz`` on the steady clock, ROS time when ``use_sim_time``):
latest joint state, matched by name -> state vector in the model plant's order -> one
``Controller.step`` -> one Float64MultiArray ``[force_N]`` on ``command_topic``.  Safety: stale or
absent joint state, core errors and non-finite outputs publish 0 N (the last two make the
diagnostics window ERROR); ``~/signals`` never carries NaN/inf (such a sample is dropped and
counted); 0 N on deactivate, on SIGINT/SIGTERM and on an unexpected exception before the process
exits.  See docs/ros_nodes.md.

Time: the loop timer, dt and the receipt time used for staleness all come from one clock, chosen at
configure and at activate: the node's ROS clock when ``use_sim_time`` is true (so a paused or slowed
simulation does not make states look stale), the steady clock otherwise.

Parameter changes are checked as a whole: while unconfigured, or when a ``reconfigure`` parameter
changes, the merged set (current + pending + new) must build a controller; when configured, live
changes go through the running core's ``set_gains``.  Either way a refusal carries the core's reason.
"""
from __future__ import annotations

import math
import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from .node_common import (JointStateReader, LoopStats, StartupError, declare_from_schema, latched_qos, run,
                          validate_changes)
from .params import CONTROLLER_PARAMS, CONTROLLER_SPECS, ParamError, ParamSpec

NODE_NAME = 'dsmfnnc_controller'

#: parameters of the node itself (not of the control law), same schema form as CONTROLLER_PARAMS
NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('autostart', 'bool', True, 'configure and activate at start (false: wait for the lifecycle '
              'services, the way an operator arms a rig)', apply='reconfigure', group='node'),
    ParamSpec('signals_every_n', 'int', 5, 'publish ~/signals every n-th control step (0 = never)', min=0,
              max=100000, group='node'),
    ParamSpec('diagnostics_period_s', 'double', 1.0, 'period of the /diagnostics status', 's', min=0.05,
              max=60.0, apply='reconfigure', group='node'),
)
NODE_SPECS = {p.name: p for p in NODE_PARAMS}
ALL_SPECS = {**CONTROLLER_SPECS, **NODE_SPECS}

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)


def _steady_ns() -> int:
    return time.monotonic_ns()


def _check_combination(values) -> None:
    """Build a throwaway controller from a full set of values: raises ParamError / ValueError with the
    core's reason if the combination is inconsistent (e.g. k_hat_init_n > k_hat_max_n, state_timeout_s
    shorter than two periods)."""
    from sim_plant_node.plants import make_plant

    from .control import build_controller

    gains = {k: v for k, v in values.items() if k in CONTROLLER_SPECS}
    build_controller(gains, model=make_plant(gains['model_plant']))


class ControllerNode(LifecycleNode):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        values, errors = declare_from_schema(self, CONTROLLER_PARAMS + NODE_PARAMS)
        if errors:
            raise StartupError('dsmfnnc_controller: invalid parameters, not starting:\n  ' + '\n  '.join(errors))
        try:
            _check_combination(values)
        except ValueError as exc:     # ParamError is a ValueError
            raise StartupError(f'dsmfnnc_controller: invalid parameters, not starting:\n  {exc}') from None
        self._values = values                       # last valid value of every param
        self._pending: dict[str, object] = {}       # 'reconfigure' changes waiting for configure
        self._ctrl = None
        self._reader: JointStateReader | None = None
        self._cmd_pub = None
        self._sig_pub = None
        self._js_sub = None
        self._act_sub = None
        self._actuator_enabled: bool | None = None   # from actuator_enabled_topic; None: nothing heard
        self._timer = None
        self._active = False
        self._latest_state = None
        self._latest_rx_ns = 0
        self._clock_ns = _steady_ns                 # loop clock: steady, or the ROS clock with use_sim_time
        self._clock_is_ros = False
        self._stale = False
        self._stale_reaction_ms = float('nan')
        self._last_step_ns: int | None = None
        self._step_count = 0
        self._counters = dict.fromkeys(('rejected_nonfinite', 'rejected_missing_joint', 'rejected_malformed',
                                        'rejected_implausible',
                                        'stale_events', 'core_errors', 'nonfinite_outputs', 'nonfinite_signals',
                                        'commands_published', 'zero_commands_published', 'actuator_off_events'), 0)
        self._window_errors = 0                    # core errors + non-finite outputs since the last diagnostics
        self._last_err_log = 0.0
        self._stats = LoopStats(1.0 / values['rate_hz'])
        self._cmd_msg = Float64MultiArray()
        self._sig_msg = self._make_signals_msg()

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_timer = None
        self._make_diag_timer()
        self.create_service(Trigger, '~/reset_adaptation', self._srv_reset_adaptation)
        self.create_service(Trigger, '~/save_weights', self._srv_save_weights)
        self.create_service(Trigger, '~/load_weights', self._srv_load_weights)
        self.get_logger().info(f"law {values['law']} at {values['rate_hz']:g} Hz on {values['command_topic']}; "
                               f"autostart {values['autostart']}")
        if values['autostart']:
            self.trigger_configure()
            if self._state_machine.current_state[1] == 'inactive':
                self.trigger_activate()

    # -- lifecycle ------------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        from sim_plant_node.plants import make_plant

        from .control import build_controller

        merged = {**self._values, **self._pending}
        gains = {k: v for k, v in merged.items() if k in CONTROLLER_SPECS}
        try:
            model = make_plant(gains['model_plant'])
            ctrl = build_controller(gains, model=model)
        except (ParamError, ValueError) as exc:
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        # the pending values are applied only once they built a controller
        self._values = merged
        applied = sorted(self._pending)
        self._pending = {}
        self._make_diag_timer()                # diagnostics_period_s applies at (re)configure
        self._select_clock()
        wf = gains['weights_file']
        if wf and os.path.exists(wf):
            if hasattr(ctrl, 'load_weights'):
                try:
                    ctrl.load_weights(wf)
                    self.get_logger().info(f'warm start: FNN weights loaded from {wf}')
                except Exception as exc:  # noqa: BLE001 - a bad file is reported, the cold start goes on
                    self.get_logger().error(f'weights_file {wf}: not loaded ({exc}); cold start')
        self._ctrl = ctrl                      # adaptation_hold follows actuator_enabled_topic from here on
        self._reader = JointStateReader(model.joints, {'cart': gains['cart_joint'], 'wedge': gains['wedge_joint']},
                                        gains['state_abs_limits'])
        self._cmd_pub = self.create_publisher(Float64MultiArray, gains['command_topic'], 10)
        self._sig_pub = self.create_publisher(Float64MultiArray, '~/signals', 10)
        self._js_sub = self.create_subscription(JointState, '/joint_states', self._on_joint_state,
                                                qos_profile_sensor_data)
        self._actuator_enabled = None
        if gains['actuator_enabled_topic']:
            self._act_sub = self.create_subscription(Bool, gains['actuator_enabled_topic'], self._on_actuator_state,
                                                     latched_qos())
        if applied:
            self.get_logger().info(f'configure applied pending parameters: {", ".join(applied)}')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = True
        self._last_step_ns = None
        self._resume_core()                    # no s1 derivative across the inactive gap
        self._make_timer()
        self.get_logger().info('active: control loop running')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        self.get_logger().info('inactive: published 0 N, control loop stopped')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        return TransitionCallbackReturn.SUCCESS

    def _stop_loop(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if self._active:
            self._publish_force(0.0)
        self._active = False

    def _teardown(self) -> None:
        for ent, destroy in ((self._js_sub, self.destroy_subscription), (self._act_sub, self.destroy_subscription),
                             (self._cmd_pub, self.destroy_publisher), (self._sig_pub, self.destroy_publisher)):
            if ent is not None:
                destroy(ent)
        self._js_sub = self._act_sub = self._cmd_pub = self._sig_pub = None
        self._ctrl = None
        self._latest_state = None

    def on_exit(self, executor) -> None:
        """SIGINT/SIGTERM: 0 N on the wire, give DDS a moment to deliver it, then return."""
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if self._cmd_pub is not None:
            for _ in range(3):
                self._publish_force(0.0)
                time.sleep(0.02)
            if executor is not None:
                executor.spin_once(timeout_sec=0.05)
            time.sleep(0.1)
            self.get_logger().info('published 0 N before exit')

    # -- loop -----------------------------------------------------------------------------------------
    def _select_clock(self) -> None:
        """The loop's clock: the node's ROS clock with use_sim_time, the steady clock otherwise.  A state
        received on the other clock cannot be aged on this one, so it is dropped on a change."""
        use_ros = bool(self.get_parameter('use_sim_time').value)
        if use_ros != self._clock_is_ros:
            self._latest_state = None
            self._stale = False
        self._clock_is_ros = use_ros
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

    def _on_actuator_state(self, msg: Bool) -> None:
        """actuator_enabled_topic: the drive applies the force (true) or not (false, e.g. disabled or
        faulted): while not, the law's adaptation is held (Controller.adaptation_hold)."""
        enabled = bool(msg.data)
        if enabled == self._actuator_enabled:
            return
        if not enabled and self._actuator_enabled is None:      # at start the drive waits for our commands
            self.get_logger().info('the drive is not enabled (yet): adaptation held until it is')
        elif not enabled:
            self._counters['actuator_off_events'] += 1
            self.get_logger().warning('the drive reports it does not apply the force: adaptation held')
        elif self._actuator_enabled is not None:
            self.get_logger().info('the drive applies the force again: adaptation resumed')
        self._actuator_enabled = enabled
        if self._ctrl is not None:
            self._ctrl.adaptation_hold = not enabled

    def _resume_core(self) -> None:
        # Controller.resume (core): forget the filters, keep the adaptation
        if self._ctrl is not None:
            self._ctrl.resume()

    def _make_timer(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        period = 1.0 / self._values['rate_hz']
        self._select_clock()
        clock = self.get_clock() if self._clock_is_ros else Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(period, self._on_tick, clock=clock)
        self._stats.set_period(period)
        self._last_step_ns = None

    def _on_joint_state(self, msg: JointState) -> None:
        state, why = self._reader.read(msg.name, msg.position, msg.velocity)
        if state is None:
            key = {'missing': 'rejected_missing_joint', 'malformed': 'rejected_malformed',
                   'nonfinite': 'rejected_nonfinite', 'implausible': 'rejected_implausible'}[why]
            self._counters[key] += 1
            self._throttled_warn(f'joint state rejected ({why}); names {list(msg.name)}'
                                 + (f", limits {self._values['state_abs_limits']}" if why == 'implausible' else ''))
            return
        self._latest_state = state
        self._latest_rx_ns = self._clock_ns()

    def _on_tick(self) -> None:
        now = self._clock_ns()
        self._stats.tick(now)
        timeout = self._values['state_timeout_s']
        state = self._latest_state
        period_ns = 1e9 / self._values['rate_hz']
        # A command is held for one period, so the state it is computed from must still be younger than
        # the timeout at the next tick: stale when age + period > timeout.
        if state is None or (timeout > 0.0 and now - self._latest_rx_ns + period_ns > timeout * 1e9):
            self._last_step_ns = None
            self._publish_force(0.0)
            if state is not None and not self._stale:
                self._stale = True
                self._counters['stale_events'] += 1
                # time from the receipt of the last fresh state to this first 0 N on the wire
                self._stale_reaction_ms = (self._clock_ns() - self._latest_rx_ns) * 1e-6
                self.get_logger().error(f'joint state older than state_timeout_s={timeout:g} s: publishing 0 N '
                                        f'({self._stale_reaction_ms:.1f} ms after the last state)')
            return
        if self._stale:
            self._stale = False
            self._resume_core()                # the first step after the gap: no derivative spike
            self.get_logger().info('joint state fresh again: control resumed')
        dt_ns = period_ns if self._last_step_ns is None else now - self._last_step_ns
        if not 0 < dt_ns < 10 * period_ns:
            dt_ns = period_ns
        self._last_step_ns = now
        t0 = time.perf_counter_ns()
        try:
            u = self._ctrl.step(state, dt_ns * 1e-9)
        except (ValueError, ArithmeticError) as exc:
            self._counters['core_errors'] += 1
            self._window_errors += 1
            self._throttled_warn(f'control step failed ({exc}): publishing 0 N', error=True)
            u = 0.0
        self._stats.computed(time.perf_counter_ns() - t0)
        u = float(u)
        lim = self._values['force_limit_n']
        if not math.isfinite(u):
            self._counters['nonfinite_outputs'] += 1
            self._window_errors += 1
            self._throttled_warn('non-finite force from the control law: publishing 0 N', error=True)
            u = 0.0
        elif u > lim or u < -lim:                  # belt and braces; the law saturates already
            u = lim if u > 0 else -lim
        self._publish_force(u)
        n = self._values['signals_every_n']
        self._step_count += 1
        if n and self._step_count % n == 0:
            sig = [float(v) for v in self._ctrl.signals]
            if all(math.isfinite(v) for v in sig):
                self._sig_msg.data = sig
                self._sig_pub.publish(self._sig_msg)
            else:                              # never on the wire; the law is broken: ERROR
                self._counters['nonfinite_signals'] += 1
                self._window_errors += 1
                self._throttled_warn('non-finite internal signals: ~/signals sample dropped', error=True)

    def _publish_force(self, u: float) -> None:
        if self._cmd_pub is None:
            return
        self._cmd_msg.data = [u]
        self._cmd_pub.publish(self._cmd_msg)
        self._counters['commands_published'] += 1
        if u == 0.0:
            self._counters['zero_commands_published'] += 1

    def _throttled_warn(self, text: str, error: bool = False) -> None:
        t = time.monotonic()
        if t - self._last_err_log >= 1.0:
            self._last_err_log = t
            # one call site per severity: rclpy refuses (ValueError) a severity change at the same site
            if error:
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)

    @staticmethod
    def _make_signals_msg() -> Float64MultiArray:
        from .control.base import SIGNAL_NAMES
        msg = Float64MultiArray()
        # one dimension per signal, labelled in order, size 1: data[i] is the signal named by dim[i]
        msg.layout.dim = [MultiArrayDimension(label=name, size=1, stride=1) for name in SIGNAL_NAMES]
        msg.data = [0.0] * len(SIGNAL_NAMES)
        return msg

    # -- parameters -----------------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        values, reason = validate_changes(params, ALL_SPECS)
        if values is None:
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        reconf = {k: v for k, v in values.items() if ALL_SPECS[k].apply == 'reconfigure'}
        now = {k: v for k, v in values.items() if k not in reconf}
        gains = {k: v for k, v in now.items() if k in CONTROLLER_SPECS}
        if self._ctrl is None or reconf:
            # the whole set as the next configure will see it must build a controller
            try:
                _check_combination({**self._values, **self._pending, **values})
            except ValueError as exc:          # ParamError is a ValueError
                self.get_logger().warning(f'parameter change refused: {exc}')
                return SetParametersResult(successful=False, reason=str(exc))
        if gains and self._ctrl is not None:
            try:
                self._ctrl.set_gains(gains)
            except ParamError as exc:
                self.get_logger().warning(f'parameter change refused: {exc}')
                return SetParametersResult(successful=False, reason=str(exc))
        old_rate = self._values['rate_hz']
        self._values.update(now)
        self._pending.update(reconf)
        if self._reader is not None and ('cart_joint' in now or 'wedge_joint' in now):
            self._reader.set_names({'cart': self._values['cart_joint'], 'wedge': self._values['wedge_joint']})
        if self._reader is not None and 'state_abs_limits' in now:
            self._reader.set_limits(self._values['state_abs_limits'])
        if 'rate_hz' in now and now['rate_hz'] != old_rate and self._timer is not None:
            self._make_timer()
        msg = ''
        if reconf:
            msg = f'stored; {", ".join(sorted(reconf))} take{"s" if len(reconf) == 1 else ""} effect at the next configure ' \
                  '(deactivate, cleanup, configure, activate)'
            self.get_logger().info(f'parameters {msg}')
        if now:
            self.get_logger().info('parameters applied: ' + ', '.join(f'{k}={v}' for k, v in now.items()))
        return SetParametersResult(successful=True, reason=msg)

    # -- services -------------------------------------------------------------------------------------
    def _srv_reset_adaptation(self, request, response):
        if self._ctrl is None:
            response.success, response.message = False, 'not configured'
        elif hasattr(self._ctrl, 'reset_adaptation'):
            self._ctrl.reset_adaptation()
            response.success, response.message = True, ('adaptation reset (Theta, K_hat back to 0, k_hat_init_n '
                                                         'or to the loaded warm start)')
        else:
            self._ctrl.reset()
            response.success, response.message = True, f'law {self._values["law"]} has no adaptation; state reset'
        return response

    def _weights_call(self, response, op: str):
        path = self._values['weights_file'] if 'weights_file' not in self._pending else self._pending['weights_file']
        if self._ctrl is None:
            response.success, response.message = False, 'not configured'
        elif not hasattr(self._ctrl, f'{op}_weights'):
            response.success, response.message = False, f'law {self._values["law"]} has no FNN weights'
        elif not path:
            response.success, response.message = False, 'parameter weights_file is empty'
        else:
            try:
                getattr(self._ctrl, f'{op}_weights')(path)
                response.success, response.message = True, f'{op}d FNN weights {"to" if op == "save" else "from"} {path}'
            except Exception as exc:  # noqa: BLE001 - reported to the caller, controller unchanged
                response.success, response.message = False, f'{op} {path} failed: {exc}'
        self.get_logger().info(response.message)
        return response

    def _srv_save_weights(self, request, response):
        return self._weights_call(response, 'save')

    def _srv_load_weights(self, request, response):
        return self._weights_call(response, 'load')

    # -- diagnostics ----------------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        w = self._stats.window()
        lc = self._state_machine.current_state[1] if hasattr(self, '_state_machine') else '?'
        st = DiagnosticStatus(name=f'{self.get_name()}: control loop', hardware_id=self.get_fully_qualified_name())
        rate = self._values['rate_hz']
        if not self._active:
            st.level, st.message = STALE, f'{lc}: not controlling'
        elif self._stale:
            st.level, st.message = ERROR, 'joint state stale: publishing 0 N'
        elif self._latest_state is None:
            st.level, st.message = WARN, 'waiting for joint states: publishing 0 N'
        elif self._window_errors:
            st.level, st.message = ERROR, (f'{self._window_errors} control step errors or non-finite outputs '
                                           'in this window: 0 N published for them')
        elif self._actuator_enabled is False:
            st.level, st.message = WARN, 'the drive does not apply the force: adaptation held'
        elif w['rate_hz'] < 0.9 * rate:
            st.level, st.message = WARN, f'loop rate {w["rate_hz"]:.0f} Hz below 90 % of {rate:g} Hz'
        else:
            st.level, st.message = OK, 'controlling'
        self._window_errors = 0
        kv = [('lifecycle_state', lc), ('law', self._values['law']), ('rate_hz_set', f'{rate:g}'),
              ('rate_hz_achieved', f'{w["rate_hz"]:.1f}'),
              ('period_error_p99_ms', f'{w["period_error_p99_ms"]:.3f}'),
              ('period_max_ms', f'{w["period_max_ms"]:.3f}'),
              ('compute_mean_us', f'{w["compute_mean_us"]:.1f}'), ('compute_max_us', f'{w["compute_max_us"]:.1f}'),
              ('state_age_ms', f'{(self._clock_ns() - self._latest_rx_ns) * 1e-6:.1f}' if self._latest_state else 'none'),
              ('clock', 'ros' if self._clock_is_ros else 'steady'),
              ('actuator_enabled', 'unknown' if self._actuator_enabled is None else str(self._actuator_enabled).lower()),
              ('adaptation_held', str(bool(self._ctrl is not None and self._ctrl.adaptation_hold)).lower())]
        kv.append(('last_stale_reaction_ms', f'{self._stale_reaction_ms:.2f}'))
        kv += [(k, str(v)) for k, v in self._counters.items()]
        if self._pending:
            kv.append(('pending_reconfigure', ','.join(sorted(self._pending))))
        st.values = [KeyValue(key=k, value=v) for k, v in kv]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)


def main(args=None) -> int:
    code = run(ControllerNode, args)
    raise SystemExit(code)


if __name__ == '__main__':
    main()
