"""
The ``sim_plant`` executable: node ``seesaw_sim``, a plant of the core integrated in real time.

A thread of its own (``ticker.Ticker``, not the executor: a 1 kHz executor timer cost half a core) advances the
plant at ``publish_rate_hz`` by ``physics_substeps`` RK4 steps per publish period (the simulation stays locked to
the wall clock: a late tick is caught up with extra steps, a lag beyond ``max_catchup_s`` is dropped and counted
as an overrun), then publishes ``/joint_states`` (names from ``cart_joint``/``wedge_joint``, position + velocity
through the sensor model, ``header.stamp`` = the time of that sample on the tick grid, not the later moment it
is published).  A force command acts from its middleware receive time (the RK4 step split there; a late tick
catching up applies each command from its own arrival), is held (zero-order hold) and is replaced by 0 N when older
than ``command_timeout_s``.  Stops and track ends are
the plant's contacts.

Lockstep (``lockstep: true``): the node owns the clock instead.  It publishes ``/clock`` and advances the plant one
period of the controller's tick per force command (1/``lockstep_rate_hz``, by default the ``rate_hz`` the command
publisher reports; RK4 steps no longer than the real-time ones), with no wall-clock pacing: step k
publishes its ``/clock`` (sim time k + 1 periods: ROS time 0 means "no clock yet"), then its joint state stamped
with that time; the controller's command for it (the first one after that) is applied over the period, as
``simulate()`` applies it, and so on.  The run starts once a controller is there (subscribers on ``/clock`` and
``/joint_states``, a publisher on ``command_topic``) and has been for ``lockstep_start_delay_s``, so that its
endpoints, and those of a recorder started before it, are matched.  No command within ``lockstep_timeout_s``
(wall clock): the simulation holds, says so and resends ``/clock`` until one comes.  With the controller on
``use_sim_time`` and ``lockstep_state_wait_s`` > 0 (its tick waits for the state of its own time) the closed loop
is deterministic and steps as ``dsmfnnc-experiment`` does.  ``duration_s`` ends a run (either mode) after that
much simulated time.

Plant parameters: every field of the chosen plant's parameter dataclass is a ROS parameter
``plant_params.<field>`` (YAML ``plant_params: {I: 0.1, B: 3.0}``, CLI ``-p plant_params.I:=0.1``),
defaulting to the plant's nominal value; changes are validated at once and applied at the next
``~/reset``.
"""
from __future__ import annotations

from collections import deque
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from dsmfnnc_ros.cdr import clock_cdr, clock_matches_rclpy, JointStateCdr
from dsmfnnc_ros.models import make_plant
from dsmfnnc_ros.models.disturbance import parse_disturbance
from dsmfnnc_ros.models.sensor import RigSensor, SensorModel
from dsmfnnc_ros.node_common import (arrival_on, declare_from_schema, drained_group, LoopStats, pin_process,
                                     process_cpus_text, run, StartupError, take_waiting, validate_changes)
from dsmfnnc_ros.params.sim_plant import plant_overrides, PLANT_PARAM_PREFIX, plant_param_specs, SIM_PARAMS, SIM_SPECS
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from .lockstep import CommandThread, ControllerRate, decide_rate, lockstep_step
from .ticker import Ticker

NODE_NAME = 'seesaw_sim'


def build_sensor(values, plant):
    """Build the sensor model the parameters ask for (``sensor_model``); raise ValueError with the reason."""
    if values['sensor_model'] == 'rig':
        if any(values['sensor_position_quantum']) or any(values['sensor_noise_std']):
            raise ValueError('sensor_model rig has its own quantisation and no noise: set sensor_position_quantum '
                             'and sensor_noise_std to 0')
        # real time: one encoder frame per publish tick; lockstep: the rig's own 1 kHz frames, as dsmfnnc-experiment
        rate = {} if values['lockstep'] else {'encoder_rate_hz': values['publish_rate_hz']}
        try:
            return RigSensor.for_plant(plant, **rate)
        except ValueError as exc:
            raise ValueError(f'sensor_model rig: {exc}') from None
    return SensorModel(values['sensor_position_quantum'], values['sensor_noise_std'], values['sensor_seed'])


class SimPlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        values, errors = declare_from_schema(self, SIM_PARAMS)
        if not errors:           # the plant's own parameters, once the plant is known
            plant_specs = plant_param_specs(values['plant'], 'reset')
            plant_values, errors = declare_from_schema(self, plant_specs)
        if errors:
            raise StartupError('seesaw_sim: invalid parameters, not starting:\n  ' + '\n  '.join(errors))
        self._specs = {**SIM_SPECS, **{sp.name: sp for sp in plant_specs}}
        self._values = values
        self._overrides = plant_overrides(plant_values)
        self._counters = dict.fromkeys(('rejected_malformed', 'rejected_nonfinite', 'commands_received',
                                        'command_timeouts', 'overruns', 'resets', 'lockstep_unexpected_commands'), 0)
        self._dropped_s = 0.0                 # real time the simulation skipped at overruns
        self._u = 0.0
        self._u_rx_ns = 0
        self._cmd_stale = True
        self._pending: deque[tuple[int, float]] = deque(maxlen=1024)   # real time: (arrival ns, force) not applied yet
        self._impulse = 0.0                   # real time: the integral of the applied force over this tick (N s)
        self._u_span = (math.inf, -math.inf)
        self._traj: list[tuple] = []
        self._js = JointState()
        self._js_cdr: JointStateCdr | None = None     # the joint state serialised by hand (dsmfnnc_ros.cdr)
        self._js_cdr_names: list | None = None      # ... for these names (checked against rclpy once each)
        self._ticker = None                   # real time: the thread that ticks the plant (ticker.Ticker)
        try:                                  # builds the plant, disturbance and sensor: the start-up check
            self._reset_sim()
        except ValueError as exc:
            raise StartupError(f'seesaw_sim: invalid parameters, not starting: {exc}') from None
        self._stats = LoopStats(1.0 / values['publish_rate_hz'])
        self.done = False                     # duration_s reached: run() ends the spin
        self._lockstep = bool(values['lockstep'])
        self._lock = threading.Lock()         # lockstep: the command thread's step vs. the executor's callbacks
        self._cmd_thread = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._pub = self.create_publisher(JointState, '/joint_states', 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # lockstep: a lost command would stall the run, so commands are taken reliably (the controller offers it),
        # each as it arrives by a thread of its own (it drives the step); real time: the tick takes those that
        # arrived since the last one.  Never by the executor.
        self._cmd_sub = self.create_subscription(Float64MultiArray, values['command_topic'], lambda msg: None,
                                                 QoSProfile(depth=10) if self._lockstep else qos_profile_sensor_data,
                                                 callback_group=drained_group())
        self.create_service(Trigger, '~/reset', self._srv_reset)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self._lockstep:
            self._clock_pub = self.create_publisher(ClockMsg, '/clock', 10)
            self._clock_msg = ClockMsg()
            self._clock_raw = clock_matches_rclpy()  # /clock serialised by hand (dsmfnnc_ros.cdr), if rclpy agrees
            self.create_timer(0.05, self._lockstep_watchdog, clock=steady)
            self._cmd_thread = CommandThread(self, self._cmd_sub, self._take_command, self._lock,
                                             on_error=self._on_command_thread_error)
        else:
            self._make_timer()
            self._ticker = Ticker(self._on_tick, self._next_tick_ns, self._lock, priority=values['realtime_priority'],
                                  on_scheduling=self._on_tick_scheduling, on_error=self._on_command_thread_error)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self._scheduling = 'normal'
        # the threads started below inherit it
        pin_process(self.get_logger(), values['cpu_affinity'], self.get_fully_qualified_name())
        self.get_logger().info(f'{values["plant"]} at {values["publish_rate_hz"]:g} Hz x {values["physics_substeps"]} '
                               f'substeps, x0 {self._x.tolist()}, disturbance {values["disturbance"]}')
        if self._cmd_thread is not None:
            self._cmd_thread.start()
        if self._ticker is not None:
            self._ticker.start()

    def _stop_command_thread(self) -> None:
        """Stop the thread that steps the plant (lockstep's command thread or the real-time ticker)."""
        for name in ('_cmd_thread', '_ticker'):
            if getattr(self, name, None) is not None:
                getattr(self, name).stop()
                setattr(self, name, None)

    def _on_command_thread_error(self, exc: BaseException) -> None:
        self.get_logger().fatal(f'the simulation thread failed: {type(exc).__name__}: {exc}; exiting')
        self.exit_code = 1
        self.done = True

    def _on_tick_scheduling(self, text: str, refused: bool) -> None:
        """From the ticker as it starts with realtime_priority > 0: the scheduling it got, or why not."""
        if refused:
            self.get_logger().warning(f'realtime_priority: {text}; the plant ticks with normal scheduling')
        else:
            self._scheduling = text

    def destroy_node(self) -> None:
        self._stop_command_thread()
        super().destroy_node()

    # -- simulation -----------------------------------------------------------------------------------
    def _reset_sim(self) -> None:
        v = self._values
        self._plant = make_plant(v['plant'], **self._overrides)
        self._dist = parse_disturbance(v['disturbance'])
        self._sensor = build_sensor(v, self._plant)
        self._sensor_observe = getattr(self._sensor, 'observe', None)   # RigSensor samples on sim time
        self._x = np.array(v['x0'], dtype=float)
        self._plant.apply_contacts(self._x)
        self._t = 0.0
        self._ticks_done = 0
        self._pending.clear()
        self._t0_ns = time.monotonic_ns()
        self._diverged = False
        self._holding = bool(v['start_on_command']) and not v['lockstep']
        # lockstep: the step (the controller's tick) is decided at the start, when the controller's rate is known
        self._ls = {'k': 0, 'step': None, 'k0': 1, 'started': False, 'ask': None,
                    'waiting': False, 'sent_ns': 0, 'ready_since_ns': None, 'held': False, 'last': None}
        joints = {jm.role: jm for jm in self._plant.joints}
        self._roles = [r for r in ('cart', 'wedge') if r in joints]
        self._jmaps = [joints[r] for r in self._roles]
        self._js.name = [v['cart_joint'] if r == 'cart' else v['wedge_joint'] for r in self._roles]

    def _make_timer(self) -> None:
        """Re-anchor the real-time lock (start, reset, rate change): tick k is due k periods from now."""
        self._t0_ns = time.monotonic_ns()
        self._ticks_done = 0

    def _next_tick_ns(self) -> int:
        """Steady time (ns) the ticker runs ``_on_tick`` next: the next period boundary from the anchor."""
        period_ns = 1e9 / self._values['publish_rate_hz']
        if self._diverged or self._holding:
            return time.monotonic_ns() + int(period_ns) if self._diverged else self._t0_ns + int(period_ns)
        return self._t0_ns + math.ceil((self._ticks_done + 1) * period_ns) + 1_000

    def _on_tick(self) -> None:
        now = time.monotonic_ns()
        self._stats.tick(now)
        wall = time.time_ns()
        for msg, received_ns in take_waiting(self._cmd_sub):     # one that came after `now` counts from now
            self._take_command(msg, arrival_on(now, wall - now, received_ns))
        if self._diverged:
            return
        if self._holding:
            self._t0_ns = now          # the real-time lock starts at the release
            while self._pending:        # nothing is integrated while holding: the last command is the force
                rx_ns, self._u = self._pending.popleft()
                self._u_rx_ns = max(self._u_rx_ns, rx_ns)
            self._publish_state(self._x)
            return
        v = self._values
        period = 1.0 / v['publish_rate_hz']
        due = int((now - self._t0_ns) * 1e-9 / period)
        lag = due - self._ticks_done
        max_lag = max(1, int(v['max_catchup_s'] / period))
        if lag > max_lag:
            self._counters['overruns'] += 1
            dropped_s = (lag - 1) * period
            self._dropped_s += dropped_s
            self.get_logger().warning(f'tick {dropped_s * 1e3:.0f} ms late (beyond max_catchup_s '
                                      f'{v["max_catchup_s"]:g} s): that time is dropped from the simulation '
                                      f'({self._dropped_s:.3f} s in all)')
            self._ticks_done = due - 1
            lag = 1
        if lag <= 0:
            return
        n = v['physics_substeps']
        period_ns = 1e9 * period
        h_ns = period_ns / n
        x = self._x
        self._impulse = 0.0
        self._u_span = (math.inf, -math.inf)      # the smallest and largest force of this tick
        t_row = self._t
        t0 = time.perf_counter_ns()
        for k in range(lag):
            start_ns = self._t0_ns + (self._ticks_done + k) * period_ns
            for j in range(n):
                x = self._advance(x, start_ns + j * h_ns, start_ns + (j + 1) * h_ns)
        self._ticks_done += lag
        self._stats.computed(time.perf_counter_ns() - t0)
        # the row's force: the mean of what acted over its span (commands act from their arrival, within it)
        lo, hi = self._u_span
        u_row = min(max(self._impulse / (self._t - t_row), lo), hi) if self._t > t_row else self._u
        if not self._take_step(x, u_row):
            return
        # stamped with the sample's own time, not the (later) moment it goes out: wall and steady read together
        self._publish_state(x, wall - int(now - (self._t0_ns + self._ticks_done * period_ns)))
        if v['duration_s'] > 0.0 and self._t >= v['duration_s'] - 1e-9:
            self._finish()

    def _advance(self, x, a_ns: float, b_ns: float):
        """
        Integrate ``x`` over the steady-clock interval [a_ns, b_ns] (one RK4 substep) under the applied forces.

        A command takes effect when it arrived (its middleware receive time, as a drive applies it), not at the
        tick that read it: a command that arrived within the interval splits the step there; one that arrived
        before it (a late tick catching up) from its start.  Commands that arrived after b_ns wait.
        """
        pending = self._pending
        while pending and pending[0][0] <= b_ns:
            rx_ns, u = pending.popleft()
            if rx_ns > a_ns:
                x = self._rk4(x, self._applied_force(a_ns), a_ns, rx_ns)
                a_ns = rx_ns
            self._u, self._u_rx_ns, self._cmd_stale = u, rx_ns, False
        return self._rk4(x, self._applied_force(a_ns), a_ns, b_ns)

    def _rk4(self, x, u: float, a_ns: float, b_ns: float):
        h = (b_ns - a_ns) * 1e-9
        x = self._plant.rk4_step(x, u, self._dist(self._t), h)
        self._t += h
        self._impulse += u * h
        self._u_span = (min(self._u_span[0], u), max(self._u_span[1], u))
        return x

    def _applied_force(self, at_ns: float) -> float:
        """Return the force the plant gets at ``at_ns``: the last command, 0 N once older than command_timeout_s."""
        timeout = self._values['command_timeout_s']
        if timeout > 0.0 and at_ns - self._u_rx_ns > timeout * 1e9:
            if not self._cmd_stale:
                self._cmd_stale = True
                self._counters['command_timeouts'] += 1
                self.get_logger().warning(f'no command for {timeout:g} s: applying 0 N')
            return 0.0
        return self._u

    def _take_step(self, x, u: float) -> bool:
        """Keep the state ``x`` integrated under force ``u`` (and its trajectory row); False if it is not finite."""
        if not np.isfinite(x).all():
            self._diverged = True
            self.get_logger().error('plant state not finite: stopped publishing; call ~/reset')
            return False
        self._x = x
        if self._values['trajectory_file']:
            self._traj.append((self._t, *x.tolist(), u, self._dist(self._t)))
        return True

    def _finish(self) -> None:
        self.get_logger().info(f'duration_s {self._values["duration_s"]:g} s of simulated time reached: stopping')
        self.done = True

    def _publish_state(self, x, stamp_ns: int | None = None) -> None:
        """Publish the joint state of ``x`` stamped ``stamp_ns`` (ROS time; default now)."""
        if self._sensor_observe is not None:
            self._sensor_observe(self._t, x)
        y = self._sensor.measure(x)
        js = self._js
        if stamp_ns is None:
            stamp_ns = self.get_clock().now().nanoseconds
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        position = [float(y[jm.position_index]) for jm in self._jmaps]
        velocity = [float(y[jm.velocity_index]) for jm in self._jmaps]
        if self._js_cdr_names != js.name:
            self._js_cdr_names = list(js.name)
            self._js_cdr = JointStateCdr(self._js_cdr_names)
            if not self._js_cdr.matches_rclpy():
                self.get_logger().warning("the hand-serialised JointState does not read back as rclpy's: "
                                          'publishing messages (slower)')
                self._js_cdr = None
        if self._js_cdr is not None:
            self._pub.publish(self._js_cdr.pack(sec, nanosec, position, velocity))
            return
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nanosec
        js.position, js.velocity = position, velocity
        self._pub.publish(js)

    # -- lockstep -------------------------------------------------------------------------------------
    def _lockstep_watchdog(self) -> None:
        """Steady timer: start once a controller is there; say so (and resend /clock) when its command is late."""
        with self._lock:
            self._lockstep_watch()

    def _lockstep_watch(self) -> None:
        ls = self._ls
        now = time.monotonic_ns()
        if self._diverged or self.done:
            return
        if not ls['started']:
            present = (self._clock_pub.get_subscription_count() >= 1 and self._pub.get_subscription_count() >= 1
                       and self.count_publishers(self._values['command_topic']) >= 1)
            if not present:
                ls['ready_since_ns'] = ls['ask'] = ls['step'] = None
                return
            if ls['ready_since_ns'] is None:
                ls['ready_since_ns'] = now
                ls['ask'] = ControllerRate(self, self._values['command_topic'])
            ls['ask'].poll()
            if ls['ask'].result is not None and ls['step'] is None and not self._lockstep_decide(ls['ask'].result):
                return                          # refused at once
            if ls['step'] is not None and now - ls['ready_since_ns'] >= self._values['lockstep_start_delay_s'] * 1e9:
                self._lockstep_start()
            return
        if ls['waiting'] and now - ls['sent_ns'] > self._values['lockstep_timeout_s'] * 1e9:
            if not ls['held']:
                ls['held'] = True
                self._counters['command_timeouts'] += 1
                self.get_logger().warning(f'lockstep: no command for sim time {self._lockstep_time_ns() * 1e-9:.3f} s '
                                          f'within {self._values["lockstep_timeout_s"]:g} s: holding (controller '
                                          'gone?); resending /clock')
                ls['ask'] = ControllerRate(self, self._values['command_topic'])   # or at another rate now?
            self._clock_pub.publish(self._clock_msg)   # the same time again: harmless if it had arrived
            ls['sent_ns'] = now
        if ls['held'] and ls['ask'] is not None:
            ls['ask'].poll()
            if ls['ask'].result is not None:
                rates = {n: a['rate_hz'] for n, a in ls['ask'].result.items() if isinstance(a.get('rate_hz'), float)}
                ls['ask'] = None
                other = {n: r for n, r in rates.items() if r != ls['step'].rate_hz}
                if other:
                    named = ', '.join(f'{n} {r:g} Hz' for n, r in sorted(other.items()))
                    self.get_logger().error(f'lockstep: the command publishers tick at another rate than the '
                                            f'lockstep\'s {ls["step"].rate_hz:g} Hz ({named}): no command will come '
                                            'at this sim time; restart both')

    def _lockstep_decide(self, answers: dict) -> bool:
        """Take the controller's tick (its rate_hz, or lockstep_rate_hz) as the step, or refuse naming the rates."""
        ls, v, log = self._ls, self._values, self.get_logger()
        rate, source, warnings = decide_rate(answers, v['lockstep_rate_hz'], v['command_topic'])
        if rate is None:
            log.error(f'lockstep: cannot start: {source}')
            self.exit_code = 1
            self.done = True
            return False
        for text in warnings:
            log.warning(f'lockstep: {text}')
        ls['step'] = lockstep_step(rate, v['publish_rate_hz'], v['physics_substeps'])
        ls['source'] = source
        return True

    def _lockstep_start(self) -> None:
        """Step 0: the run starts on the step decided."""
        ls, v = self._ls, self._values
        step = ls['step']
        ls['last'] = int(round(v['duration_s'] * step.rate_hz)) if v['duration_s'] > 0 else None
        ls['started'] = True
        self._stats.set_period(1.0 / step.rate_hz)
        self.get_logger().info(f'lockstep: a controller is there, stepping at {step.rate_hz:g} Hz ({ls["source"]}), '
                               f'{step.substeps} RK4 steps of {step.h_s * 1e3:g} ms each; starting at sim time '
                               f'{ls["k0"] * step.period_ns * 1e-9:g} s')
        self._lockstep_publish()

    def _lockstep_time_ns(self) -> int:
        return (self._ls['k'] + self._ls['k0']) * self._ls['step'].period_ns

    def _lockstep_publish(self) -> None:
        """Publish step k: its /clock, then its joint state (stamped with that time); wait for the command."""
        ls = self._ls
        t_ns = self._lockstep_time_ns()
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
        self._clock_pub.publish(clock_cdr(t_ns) if self._clock_raw else self._clock_msg)
        self._publish_state(self._x, t_ns)
        ls['waiting'] = True
        ls['sent_ns'] = time.monotonic_ns()

    def _lockstep_step(self, u: float) -> None:
        """Apply the command of step k over one period (as simulate() does), then publish step k + 1."""
        ls = self._ls
        ls['waiting'] = False
        if ls['held']:
            ls['held'] = False
            self.get_logger().info('lockstep: commands again, resuming')
        if ls['last'] is not None and ls['k'] >= ls['last']:
            self._finish()
            return
        step = ls['step']
        n = step.substeps
        period = 1.0 / step.rate_hz
        h = period / n
        t = ls['k'] * period
        x = self._x
        t0 = time.perf_counter_ns()
        for j in range(n):
            x = self._plant.rk4_step(x, u, self._dist(t + j * h), h)
            if self._sensor_observe is not None:
                self._sensor_observe(t + (j + 1) * h, x)
        self._stats.computed(time.perf_counter_ns() - t0)
        self._stats.tick(time.monotonic_ns())
        ls['k'] += 1
        self._t = ls['k'] * period
        if self._take_step(x, u):
            self._lockstep_publish()

    def _take_command(self, msg: Float64MultiArray, rx_ns: int) -> None:
        """Take a force command received at ``rx_ns`` (steady clock)."""
        data = msg.data
        if len(data) != 1:
            self._counters['rejected_malformed'] += 1
            return
        u = float(data[0])
        if not math.isfinite(u):
            self._counters['rejected_nonfinite'] += 1
            return
        self._counters['commands_received'] += 1
        if not self._lockstep:             # applied from its arrival by the tick (_advance)
            self._pending.append((rx_ns, u))
        else:
            self._u = u
            self._u_rx_ns = rx_ns
            self._cmd_stale = False
            if self._ls['waiting'] and not self._diverged and not self.done:
                self._lockstep_step(u)
            else:
                self._counters['lockstep_unexpected_commands'] += 1
            return
        if self._holding and u != 0.0:
            self._holding = False
            self._u_rx_ns = rx_ns          # the held force counts as fresh up to the release command
            self.get_logger().info(f'first command ({u:.3f} N): released, simulation clock started')

    # -- parameters / services ------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        with self._lock:
            return self._set_parameters(params)

    def _set_parameters(self, params) -> SetParametersResult:
        vals, reason = validate_changes(self, params, self._specs)
        if vals is None:
            return SetParametersResult(successful=False, reason=reason)
        new_over = plant_overrides(vals)
        new_vals = {k: v for k, v in vals.items() if not k.startswith(PLANT_PARAM_PREFIX)}
        try:                         # what the next ~/reset will build must build
            plant = make_plant(self._values['plant'], **{**self._overrides, **new_over})
            if 'disturbance' in new_vals:
                parse_disturbance(new_vals['disturbance'])
            build_sensor({**self._values, **new_vals}, plant)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        rate_changed = 'publish_rate_hz' in new_vals and new_vals['publish_rate_hz'] != self._values['publish_rate_hz']
        if rate_changed and self._lockstep:
            return SetParametersResult(successful=False, reason='publish_rate_hz is the lockstep period: restart to '
                                       'change it')
        self._values.update(new_vals)
        self._overrides.update(new_over)
        if 'cart_joint' in new_vals or 'wedge_joint' in new_vals:
            self._js.name = [self._values['cart_joint'] if r == 'cart' else self._values['wedge_joint']
                             for r in self._roles]
        if rate_changed:
            self._make_timer()
            self._stats.set_period(1.0 / self._values['publish_rate_hz'])
        if self._lockstep and self._ls['started'] and 'physics_substeps' in new_vals:
            self._ls['step'] = lockstep_step(self._ls['step'].rate_hz, self._values['publish_rate_hz'],
                                             self._values['physics_substeps'])
        later = [k for k in vals if self._specs[k].apply == 'reset']
        return SetParametersResult(successful=True,
                                   reason=f'{", ".join(later)} apply at the next ~/reset' if later else '')

    def _srv_reset(self, request, response):
        with self._lock:
            return self._reset(response)

    def _reset(self, response):
        if self._lockstep:
            response.success = False
            response.message = 'lockstep: the clock cannot run backwards under a running controller; restart both'
            return response
        try:
            self._reset_sim()
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            return response
        self._make_timer()
        self._counters['resets'] += 1
        response.success = True
        response.message = f'reset to x0 {self._x.tolist()}'
        self.get_logger().info(response.message)
        return response

    def _publish_diagnostics(self) -> None:
        w = self._stats.window()
        st = DiagnosticStatus(name=f'{self.get_name()}: simulation', hardware_id=self.get_fully_qualified_name())
        rate = self._values['publish_rate_hz']
        # what discovery found: a peer that never answers shows here as 0
        command_publishers = self._cmd_sub.get_publisher_count()
        if self._diverged:
            st.level, st.message = DiagnosticStatus.ERROR, 'plant state not finite; call ~/reset'
        elif self._lockstep:
            ls = self._ls
            if not ls['started']:
                st.level, st.message = DiagnosticStatus.OK, 'lockstep: waiting for a controller'
            elif ls['held']:
                st.level, st.message = DiagnosticStatus.WARN, (f'lockstep: holding, no command for sim time '
                                                               f'{self._lockstep_time_ns() * 1e-9:.3f} s')
            else:
                st.level, st.message = DiagnosticStatus.OK, f'lockstep: {w["rate_hz"]:.0f} steps/s'
        elif self._holding and command_publishers == 0:
            st.level, st.message = DiagnosticStatus.OK, ('holding x0 until the first non-zero command; no publisher '
                                                         f'of {self._values["command_topic"]} discovered')
        elif self._holding:
            st.level, st.message = DiagnosticStatus.OK, 'holding x0 until the first non-zero command'
        elif self._cmd_stale:
            st.level, st.message = DiagnosticStatus.WARN, 'no fresh command: applying 0 N'
        elif w['rate_hz'] < 0.9 * rate:
            st.level, st.message = DiagnosticStatus.WARN, f'tick rate {w["rate_hz"]:.0f} Hz below 90 % of {rate:g} Hz'
        else:
            st.level, st.message = DiagnosticStatus.OK, 'simulating'
        kv = [('plant', self._values['plant']), ('sim_time_s', f'{self._t:.3f}'),
              ('tick_rate_hz', f'{w["rate_hz"]:.1f}'), ('period_error_p99_ms', f'{w["period_error_p99_ms"]:.3f}'),
              ('period_max_ms', f'{w["period_max_ms"]:.3f}'),
              ('physics_mean_us', f'{w["compute_mean_us"]:.1f}'), ('scheduling', self._scheduling),
              ('cpu_affinity', process_cpus_text()),
              ('force_applied_n', f'{self._u if not self._cmd_stale else 0.0:.4f}'),
              ('state', ' '.join(f'{v:.5f}' for v in self._x)),
              ('command_publishers', str(command_publishers)),
              ('joint_state_subscribers', str(self._pub.get_subscription_count()))]
        kv += [(k, str(v)) for k, v in self._counters.items()]
        kv.append(('dropped_s', f'{self._dropped_s:.3f}'))
        if self._lockstep and self._ls['started']:
            kv += [('lockstep_rate_hz', f'{self._ls["step"].rate_hz:g}'),
                   ('lockstep_substeps', str(self._ls['step'].substeps))]
        st.values = [KeyValue(key=k, value=v) for k, v in kv]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)

    def on_exit(self, executor) -> None:
        self._stop_command_thread()
        path = self._values['trajectory_file']
        if path and self._traj:
            names = ','.join(['t_s', *self._plant.state_names, 'u_n', 'd'])
            np.savetxt(path, np.array(self._traj), delimiter=',', header=names, comments='')
            self.get_logger().info(f'trajectory written to {path} ({len(self._traj)} rows)')


def main(args=None) -> int:
    raise SystemExit(run(SimPlantNode, args))


if __name__ == '__main__':
    main()
