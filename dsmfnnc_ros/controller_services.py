"""
The controller node's services and its /diagnostics status, apart from its wiring (``controller_node``).

``ControllerServices``: ``~/reset_adaptation``, ``~/save_weights``, ``~/load_weights``, ``~/start_excitation``,
``~/stop_excitation`` (std_srvs/Trigger) and ``~/switch_parameters`` (rcl_interfaces/SetParametersAtomically: a new
configuration switched to between two steps, the law never off; docs/ros_nodes.md).  ``ControllerDiagnostics``:
one DiagnosticStatus a ``diagnostics_period_s`` on /diagnostics - the level and message the loop's state deserves,
the loop's timing window, counters and the estimator's summary.  Both are mixed into ``ControllerNode`` and run on
its executor under its lock (``locked``), never beside a step of the loop thread.
"""
from __future__ import annotations

import functools
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from .control.estimators import scale_warning
from .control.model import DESIGNED
from .node_common import GcPauses, process_cpus_text, validate_changes
from .params import ALL_SPECS, NOT_SWITCHED_LIVE

OK, WARN, ERROR, STALE_LEVEL = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                                DiagnosticStatus.STALE)


def locked(method):
    """Run an executor callback under the node's lock: never beside a step of the loop thread."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)
    return wrapper


class ControllerServices:
    """The node's Trigger services (a mixin of ``ControllerNode``: its ``loop``, ``_values``, ``_lock`` ...)."""

    def _create_services(self) -> None:
        self.create_service(Trigger, '~/reset_adaptation', self._srv_reset_adaptation)
        self.create_service(Trigger, '~/save_weights', self._srv_save_weights)
        self.create_service(Trigger, '~/load_weights', self._srv_load_weights)
        self.create_service(Trigger, '~/start_excitation', self._srv_start_excitation)
        self.create_service(Trigger, '~/stop_excitation', self._srv_stop_excitation)
        self.create_service(SetParametersAtomically, '~/switch_parameters', self._srv_switch_parameters)

    @locked
    def _srv_reset_adaptation(self, request, response):
        ctrl = self.loop.controller if self.loop is not None else None
        if ctrl is None:
            response.success, response.message = False, 'not configured'
        elif hasattr(ctrl, 'reset_adaptation'):
            ctrl.reset_adaptation()
            response.success, response.message = True, ('adaptation reset (Theta, K_hat back to 0, k_hat_init_n '
                                                        'or to the loaded warm start)')
        else:
            ctrl.reset()
            response.success, response.message = True, f'law {self._values["law"]} has no adaptation; state reset'
        return response

    @locked
    def _weights_call(self, response, op: str, done: str):
        path = self._pending.get('weights_file', self._values['weights_file'])
        ctrl = self.loop.controller if self.loop is not None else None
        if ctrl is None:
            response.success, response.message = False, 'not configured'
        elif not hasattr(ctrl, f'{op}_weights'):
            response.success, response.message = False, f'law {self._values["law"]} has no FNN weights'
        elif not path:
            response.success, response.message = False, 'parameter weights_file is empty'
        else:
            try:
                getattr(ctrl, f'{op}_weights')(path)
                direction = 'to' if op == 'save' else 'from'
                response.success, response.message = True, f'{done} FNN weights {direction} {path}'
            except Exception as exc:  # noqa: BLE001 - reported to the caller, controller unchanged
                response.success, response.message = False, f'{op} {path} failed: {exc}'
        self.get_logger().info(response.message)
        return response

    @locked
    def _srv_start_excitation(self, request, response):
        """Add the identification excitation (``excitation_*``) to the force, for dsmfnnc-identify."""
        if self.loop is None or not self._active:
            response.success, response.message = False, f'not controlling ({self.lifecycle_state})'
        else:
            refused = self.loop.start_excitation(self._clock_ns())
            response.success = not refused
            response.message = (f'excitation refused: {refused}' if refused
                                else f'excitation {self.loop.excitation_last}')
        if response.success:                   # one call site per severity (rclpy refuses a change at one)
            self.get_logger().info(response.message)
        else:
            self.get_logger().warning(response.message)
        return response

    @locked
    def _srv_stop_excitation(self, request, response):
        stopped = self.loop is not None and self.loop.stop_excitation('stopped by ~/stop_excitation')
        response.success = True
        response.message = 'excitation stopped' if stopped else 'no excitation was running'
        self.get_logger().info(response.message)
        return response

    def _srv_switch_parameters(self, request, response):
        """
        Switch to the request's parameters (with any pending ones) between two steps of the running loop.

        All or none, as SetParametersAtomically: the whole set is checked and its law, model, estimator and loop
        built beside the running loop (outside the lock: the loop steps on meanwhile), then the node's parameters
        are set and, under the lock, the new loop takes over from the old one (``ControlLoop.take_over``): no tick
        without a law, no mixed configuration.  Refused with the reason while unconfigured, for parameters that are
        not the controller's or that apply only at a restart, and for changes of ``NOT_SWITCHED_LIVE`` ones
        (pending changes of those stay pending).  The executor is single-threaded, so no parameter change comes
        between the check and the switch; its other callbacks (the drive's status) wait for the build.
        """
        t0 = time.perf_counter()
        try:
            params = [Parameter.from_parameter_msg(p) for p in request.parameters]
        except (ValueError, TypeError) as exc:          # a type outside ParameterType's
            params, reason = [], f'a parameter of no known type: {exc}'
        else:
            with self._lock:
                reason, merged = self._switch_check(params)
        new = None
        if not reason:
            # the build holds the GIL for tens of ms; the loop's thread gets it back within the 0.5 ms switch interval
            # its start set (node_common.shorten_gil_switch_interval)
            try:
                new = self._build_loop(merged)
            except ValueError as exc:                  # ParamError is a ValueError
                reason = str(exc)
            except Exception as exc:  # noqa: BLE001 - whatever a set fails with is a refusal, never the node's end
                reason = f'the new configuration did not build: {type(exc).__name__}: {exc}'
        t_built = time.perf_counter()
        if not reason:
            reason = self._switch_to(new, merged, params)
        t_switched = time.perf_counter()
        if reason:
            self.get_logger().warning(f'switch_parameters refused: {reason}')
            response.result = SetParametersResult(successful=False, reason=reason)
            return response
        names = sorted(p.name for p in params)
        held = sorted(self._pending)
        msg = (f'switched between two steps to {len(names)} parameters, the law never off (built beside the loop '
               f'in {(t_built - t0) * 1e3:.0f} ms, set and handed over in {(t_switched - t_built) * 1e3:.1f} ms)'
               + (f'; still pending (a reconfigure applies them): {", ".join(held)}' if held else ''))
        self.get_logger().info(f'{msg}: {", ".join(names) if names else "the pending ones"}')
        response.result = SetParametersResult(successful=True, reason=msg)
        return response

    def _switch_check(self, params) -> tuple[str, dict]:
        """Return ('', the values to build) or (the reason to refuse, {}) for a live switch to ``params``."""
        if self.loop is None:
            return f'{self.lifecycle_state}: nothing runs to switch from (set the parameters, then configure)', {}
        unknown = sorted(p.name for p in params if p.name not in ALL_SPECS)
        if unknown:
            return f'{", ".join(unknown)}: not switched live (only the controller\'s own parameters are)', {}
        values, reason = validate_changes(self, params, ALL_SPECS)
        if values is None:
            return reason, {}
        fixed = sorted(k for k, v in values.items() if (k in NOT_SWITCHED_LIVE or ALL_SPECS[k].apply == 'restart')
                       and v != self._values[k])
        if fixed:
            return (f'{", ".join(fixed)}: not switched live (the loop\'s wiring or thread); deactivate, cleanup, '
                    'set, configure, activate'), {}
        merged = {**self._values, **self._pending, **values}
        for k in NOT_SWITCHED_LIVE:                     # pending ones stay pending
            merged[k] = self._values[k]
        return '', merged

    def _switch_to(self, new, merged: dict, params) -> str:
        """
        Set the node's parameters to ``params``, then hand the loop to ``new`` under the lock; '' or why not.

        The parameters first, outside the lock (rclpy's checks and /parameter_events took up to 8 ms under a busy
        CPU, the loop waiting); the handover under it is attribute copies (``ControlLoop.take_over``).
        """
        result = self._set_switched(params)
        if not result.successful:
            return result.reason or 'the parameters were refused'
        with self._lock:
            old = self.loop
            excitation = old.excitation is not None
            try:
                new.take_over(old)                      # (changes ``new``; of ``old`` only its excitation)
            except Exception as exc:  # noqa: BLE001 - refused, the old loop runs on with its parameters
                self._set_switched([Parameter(p.name, value=self._values[p.name]) for p in params])
                return f'the new loop could not take over: {type(exc).__name__}: {exc}'
            self._hand_over(new, merged, {p.name for p in params})
        if excitation:
            self.get_logger().info(f'excitation {old.excitation_last}')
        return ''

    def _set_switched(self, params):
        """Set the node's parameters to what the switch checked and built (past ``_on_set_parameters``' checks)."""
        self._switching = True
        try:
            return self.set_parameters_atomically(params)
        finally:
            self._switching = False

    def _hand_over(self, new, merged: dict, named: set[str]) -> None:
        """Run ``new`` from the next tick on with ``merged`` (under the lock, after ``take_over``)."""
        self.loop = new
        if self._drive_watch is not None:
            self._drive_watch.follow(new)
        old_period, old_rate = self._values['diagnostics_period_s'], self._values['rate_hz']
        self._values = merged
        self._pending = {k: v for k, v in self._pending.items() if k in NOT_SWITCHED_LIVE and k not in named}
        if merged['diagnostics_period_s'] != old_period:
            self._make_diag_timer()
        if merged['rate_hz'] != old_rate and self._loop_thread is not None:
            self._make_timer()                         # the thread reads the new period at its next tick

    def _srv_save_weights(self, request, response):
        return self._weights_call(response, 'save', 'saved')

    def _srv_load_weights(self, request, response):
        return self._weights_call(response, 'load', 'loaded')


class ControllerDiagnostics:
    """The node's /diagnostics status (a mixin of ``ControllerNode``), published by its steady-clock timer."""

    @locked
    def _publish_diagnostics(self) -> None:
        w = self._stats.window()
        lc = self.lifecycle_state
        st = DiagnosticStatus(name=f'{self.get_name()}: control loop', hardware_id=self.get_fully_qualified_name())
        rate = self._values['rate_hz']
        loop = self.loop
        errors, stale_events = loop.window() if loop is not None else (0, 0)
        estimator = loop.estimator if loop is not None else None
        est_summary = estimator.summary() if estimator is not None else {}
        scale_problem = scale_warning(est_summary, estimator.joint_names) if estimator is not None else ''
        # a fallback that began since the last report says WARN in this one even if it is over already (a fast
        # lockstep run, a short misfit): as the stale events, an event between two reports is not lost
        fallbacks = int(est_summary.get('model_fallbacks', 0))
        seen_on, seen = self._fallbacks_reported
        fell_back = fallbacks > (seen if seen_on is estimator else 0)
        self._fallbacks_reported = (estimator, fallbacks)
        # what discovery found: a peer that never answers shows here as 0 (-1: not subscribed / not publishing)
        state_publishers = (1 if self._state_feed is not None else
                            self._js_sub.get_publisher_count() if self._js_sub is not None else -1)
        command_subscribers = self._cmd_pub.get_subscription_count() if self._cmd_pub is not None else -1
        if not self._active or loop is None:
            st.level, st.message = STALE_LEVEL, f'{lc}: not controlling'
        elif loop.stale:
            st.level, st.message = ERROR, 'joint state stale: publishing 0 N'
        elif stale_events or errors:
            parts = [f'joint state went stale {stale_events} time(s) in this window (0 N meanwhile)'] \
                if stale_events else []
            if errors:
                parts.append(f'{errors} control step errors or non-finite outputs in this window: 0 N published '
                             'for them')
            st.level, st.message = ERROR, '; '.join(parts)
        elif loop.state is None and state_publishers == 0:
            st.level, st.message = WARN, ('waiting for joint states: no publisher of /joint_states discovered '
                                          '(ROS_DOMAIN_ID, discovery range, ROS_STATIC_PEERS?): publishing 0 N')
        elif loop.state is None:
            st.level, st.message = WARN, 'waiting for joint states: publishing 0 N'
        elif loop.actuator_enabled is False:
            st.level, st.message = WARN, 'the drive does not apply the force: adaptation held'
        elif loop.actuator_pending:
            st.level, st.message = WARN, "the drive's status has not come yet: adaptation held"
        elif getattr(estimator, 'on_fallback', False) or fell_back:
            law = (': the model-free fallback law (fallback_sliding_poles_per_s, no equivalent control)'
                   if getattr(loop.controller, 'fallback_gains', None) is not None else '')
            until = ('until the model fits again (model_health_*)' if estimator.on_fallback else
                     'in this window; back on the model now')
            st.level, st.message = WARN, (f'model filter off its model ({estimator.health.reason}): the law steps on '
                                          f'the measured state{law} {until}')
        elif w['rate_hz'] < 0.9 * rate:
            st.level, st.message = WARN, f'loop rate {w["rate_hz"]:.0f} Hz below 90 % of {rate:g} Hz'
        elif scale_problem:
            st.level, st.message = WARN, (f'{scale_problem}: the encoder scale of the joint state source and '
                                          'cart_counts_per_m / wedge_counts_per_rad disagree')
        else:
            st.level, st.message = OK, 'controlling'
        kv = [('lifecycle_state', lc), ('law', self._values['law']), ('rate_hz_set', f'{rate:g}'),
              ('rate_hz_achieved', f'{w["rate_hz"]:.1f}'),
              ('period_error_p99_ms', f'{w["period_error_p99_ms"]:.3f}'),
              ('period_max_ms', f'{w["period_max_ms"]:.3f}'),
              ('missed_periods', f'{w["missed_periods"]:.0f}'), ('long_periods', f'{w["long_periods"]:.0f}'),
              ('deadline_steps', f'{w["deadline_steps"]:.0f}'),
              ('compute_mean_us', f'{w["compute_mean_us"]:.1f}'), ('compute_max_us', f'{w["compute_max_us"]:.1f}'),
              ('clock', 'ros' if self._clock_is_ros else 'steady'), ('loop_scheduling', self._scheduling),
              ('cpu_affinity', process_cpus_text()),
              ('joint_state_publishers', str(state_publishers)), ('command_subscribers', str(command_subscribers))]
        gc_window = GcPauses.install().window()     # the collector stops every thread of the process, the loop's too
        kv += [('gc_passes', str(gc_window['gc_passes'])), ('gc_max_pause_ms', f"{gc_window['gc_max_pause_ms']:.2f}")]
        if loop is not None:
            age = f'{(self._clock_ns() - loop.state_ref_ns) * 1e-6:.1f}' if loop.state is not None else 'none'
            kv += [('state_age_ms', age),
                   ('actuator_enabled', 'unknown' if loop.actuator_enabled is None
                    else str(loop.actuator_enabled).lower()),
                   ('adaptation_held', str(bool(loop.controller.adaptation_hold)).lower()),
                   ('stale_events_in_window', str(stale_events)),
                   ('last_stale_reaction_ms', f'{loop.last_stale_reaction_ms:.2f}')]
            kv += [(k, str(v)) for k, v in loop.counters.items()]
            kv.append(('excitation', loop.excitation_last))
            kv.append(('state_estimator', self._values['state_estimator']))
            g = loop.controller.gains
            if g.get('surface_design') == 'model':
                kv.append(('surface_designed', ', '.join(f'{k} {g[k]:g}' for k in DESIGNED)))
            if getattr(loop.controller, 'fallback_gains', None) is not None:
                kv += [('law_on_fallback', str(bool(loop.controller.on_fallback)).lower()),
                       ('law_switches', str(loop.controller.switches))]
            kv += [(f'estimator_{k}', f'{v:.4g}') for k, v in est_summary.items()]
        kv += [(k, str(v)) for k, v in self._published.items()]
        if self._pending:
            kv.append(('pending_reconfigure', ','.join(sorted(self._pending))))
        st.values = [KeyValue(key=k, value=v) for k, v in kv]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)
