"""
``dsmfnnc-report BAG... [--out DIR]``: metrics and plots of recorded runs (bags of ``dsmfnnc-record``).

Per bag ``DIR/<bag>/metrics.json`` (the definitions of ``dsmfnnc-experiment``'s metrics.json, computed from the
recorded states and forces) and ``DIR/<bag>/run.png`` (states, force, s1, K̂ and ‖Θ‖); ``DIR/report.md`` with one
row per bag and, given several, ``DIR/comparison.png``.  Works on bags from the rig, from ``sim_plant`` in real
time and in lockstep, and on bags whose recorder was killed.  ROS-free: the bag is read with ``mcap``.

What is taken from a bag: the joint states (``header.stamp`` is their time; positions and velocities by joint name),
the commands and the controller's ``~/signals`` (named by their layout labels); the joint names, the command topic
and the model plant come from the controller's parameter set recorded at start (``/dsmfnnc_record/parameters``),
else the shipped defaults. Commands and states are related by the order they were sent (their publish times, the DDS
source times the recorder keeps; a bag without them: its log times): a command was computed from the newest state
sent before it, and is the force of the states sent after it until the next one. Send times are the publishers'
clocks: on one machine one clock, across machines synchronised ones. t = 0 is the stamp of the state the first
command was computed from. On a lockstep bag this is exactly ``dsmfnnc-experiment``'s trajectory; a real-time bag is
related as the recorder saw it.
"""
from __future__ import annotations

import argparse
from array import array
import json
import math
from pathlib import Path
import sys

from dsmfnnc_ros.control.base import SIGNAL_NAMES
from dsmfnnc_ros.experiments.metrics import compute_metrics
from dsmfnnc_ros.experiments.plots import plt
from dsmfnnc_ros.experiments.simulate import SimResult
from dsmfnnc_ros.models import make_plant, PLANTS
from dsmfnnc_ros.params.controller import ALL_SPECS
from dsmfnnc_ros.record.bag import BagError, read_messages
import numpy as np

PARAMETERS_TOPIC = '/dsmfnnc_record/parameters'
#: what a bag without the controller's parameter set is read with: the controller's parameter defaults
DEFAULTS = {k: ALL_SPECS[k].default for k in ('cart_joint', 'wedge_joint', 'command_topic', 'model_plant')}


class ReportError(Exception):
    """A bag cannot be reported on; the message is the one-line reason."""


#: rcl_interfaces/msg/ParameterValue.type -> its field
_VALUE_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value', 5: 'byte_array_value',
                 6: 'bool_array_value', 7: 'integer_array_value', 8: 'double_array_value', 9: 'string_array_value'}


def _param_value(v):
    field = _VALUE_FIELDS.get(v.type)
    return getattr(v, field) if field else None


class RecordedRun:
    """
    The states, forces and signals of one bag, on one time axis (s, 0 at the first command's state).

    Read in two passes into compact arrays: a 10-minute bag of the loop (135 MB, 960 000 messages) took 22 s
    and 208 MB of memory here.
    """

    def __init__(self, bag, progress=None):
        self.bag = Path(bag)
        self.name = self.bag.name
        self.end = 'closed'

        def torn(f, offset, reason):
            size = Path(f).stat().st_size
            self.end = 'unclosed' if offset >= size else f'torn at byte {offset} of {size}'
        # pass 1: the parameter set and the topics (nothing but the parameters decoded)
        params = dict(DEFAULTS)
        self.parameters: dict = {}
        signals_topic = '/dsmfnnc_controller/signals'
        topics = set()
        for m in read_messages(self.bag, on_torn=torn, decode_topics=[PARAMETERS_TOPIC]):
            topics.add(m.topic)
            if m.topic == PARAMETERS_TOPIC and m.message.node.endswith('dsmfnnc_controller'):
                self.parameters = {p.name: _param_value(p.value) for p in m.message.new_parameters}
                params.update({k: self.parameters[k] for k in DEFAULTS if self.parameters.get(k) is not None})
                signals_topic = m.message.node.rstrip('/') + '/signals'
        self.topics = sorted(topics)
        if params['model_plant'] not in PLANTS:
            raise ReportError(f'{self.bag}: model_plant {params["model_plant"]!r} is not a known plant')
        self.plant = make_plant(params['model_plant'])
        names = {jm.role: params[f'{jm.role}_joint'] for jm in self.plant.joints}
        # pass 2: states, commands and signals into compact arrays (a 30 min bag has ~3 million messages)
        stamp, sent, x = array('q'), array('q'), array('d')
        cmd_sent, cmd_u = array('q'), array('d')
        sig_sent, sig = array('q'), {name: array('d') for name in SIGNAL_NAMES}
        wanted = ['/joint_states', params['command_topic'], signals_topic]
        for m in read_messages(self.bag, topics=wanted, decode=True, progress=progress):
            msg = m.message
            if m.topic == '/joint_states':
                index = {n: i for i, n in enumerate(msg.name)}
                if not all(n in index for n in names.values()) or len(msg.velocity) != len(msg.name):
                    continue
                row = [math.nan] * 4
                for jm in self.plant.joints:
                    i = index[names[jm.role]]
                    row[jm.position_index], row[jm.velocity_index] = msg.position[i], msg.velocity[i]
                stamp.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
                sent.append(m.publish_time_ns)
                x.extend(row)
            elif m.topic == params['command_topic']:
                if len(msg.data) == 1:
                    cmd_sent.append(m.publish_time_ns)
                    cmd_u.append(msg.data[0])
            else:
                sig_sent.append(m.publish_time_ns)
                for name in SIGNAL_NAMES:
                    sig[name].append(_signal(msg, name))
        if not stamp:
            raise ReportError(f'{self.bag}: no /joint_states with joints {", ".join(names.values())}')
        if not cmd_u:
            raise ReportError(f'{self.bag}: no commands on {params["command_topic"]}')
        x = np.frombuffer(x, dtype=float).reshape(-1, 4)
        # send times (MCAP publish_time: the DDS source time, one machine's clock; a bag without them: the
        # recorder's receive times, which two topics' deliveries may cross)
        order = np.argsort(np.frombuffer(sent, dtype=np.int64), kind='stable')     # in the order they were sent
        stamp_ns = np.frombuffer(stamp, dtype=np.int64)[order]
        sent_ns = np.frombuffer(sent, dtype=np.int64)[order]
        x = x[order]
        corder = np.argsort(np.frombuffer(cmd_sent, dtype=np.int64), kind='stable')
        cmd_sent_ns = np.frombuffer(cmd_sent, dtype=np.int64)[corder]
        u_cmd = np.frombuffer(cmd_u, dtype=float)[corder]
        # the state each command was computed from: the newest one sent before it
        src = np.searchsorted(sent_ns, cmd_sent_ns, side='right') - 1
        if (src < 0).all():
            raise ReportError(f'{self.bag}: no joint state arrived before a command')
        first = int(src[src >= 0][0])
        t0 = stamp_ns[first]
        keep = np.arange(stamp_ns.size) >= first
        self.t = (stamp_ns[keep] - t0) * 1e-9                   # integer ns first: epoch stamps keep their ns
        self.x = x[keep]
        # the force of a state: the first command sent after it (the one computed from it, held until the next)
        k = np.searchsorted(cmd_sent_ns, sent_ns[keep], side='left')
        self.u = u_cmd[np.clip(k, 0, u_cmd.size - 1)]
        ok = src >= first
        self.t_cmd = (stamp_ns[src[ok]] - t0) * 1e-9           # each command at the stamp of its state
        self.u_cmd = u_cmd[ok]
        # each signal sample at the stamp of the newest state sent before it
        j = np.searchsorted(sent_ns, np.frombuffer(sig_sent, dtype=np.int64), side='right') - 1
        self.signal_t = (stamp_ns[np.clip(j, 0, None)] - t0) * 1e-9
        self.signals = {name: np.frombuffer(v, dtype=float) for name, v in sig.items()}

    def metrics(self) -> dict:
        result = SimResult(t=self.t, x=self.x, u=self.u, d=np.zeros_like(self.u),
                           signals=np.zeros((self.t.size, len(SIGNAL_NAMES))))
        m = compute_metrics(self.plant, result, float(self.t[-1]))
        m.update({'bag': str(self.bag), 'duration_s': float(self.t[-1]), 'joint_states': int(self.t.size),
                  'commands': int(self.u_cmd.size), 'command_rate_hz': _rate(self.t_cmd),
                  'topics': self.topics, 'parameters_recorded': bool(self.parameters), 'recording_end': self.end})
        return m


def _signal(msg, name: str) -> float:
    labels = [d.label for d in msg.layout.dim]
    if name in labels and labels.index(name) < len(msg.data):
        return float(msg.data[labels.index(name)])
    return math.nan


def _rate(t: np.ndarray) -> float | None:
    return float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 and t[-1] > t[0] else None


def plot_recorded(path: Path, run: RecordedRun, metrics: dict) -> None:
    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    bands = run.plant.settle_bands()
    for ax, jm in zip(axes[:2], run.plant.joints):
        i = jm.position_index
        deg = run.plant.state_units[i] == 'rad'
        k = 180.0 / math.pi if deg else 1.0
        ax.plot(run.t, run.x[:, i] * k)
        if i in bands:
            for sgn in (-1, 1):
                ax.axhline(sgn * bands[i] * k, color='grey', lw=0.6, ls='--')
        ax.set_ylabel(f'{run.plant.state_names[i]} [{"deg" if deg else run.plant.state_units[i]}]')
    axes[2].plot(run.t_cmd, run.u_cmd, lw=0.8)
    axes[2].set_ylabel(f'force [{run.plant.input_unit}]')
    for ax, name, label in ((axes[3], 's1', 's1'), (axes[4], 'k_hat', 'K̂ [N]')):
        ax.plot(run.signal_t, run.signals[name], lw=0.8, label=label)
    axes[3].set_ylabel('s1')
    axes[4].set_ylabel('K̂, ‖Θ‖ [N]')
    axes[4].plot(run.signal_t, run.signals['theta_norm'], lw=0.8, label='‖Θ‖ [N]')
    axes[4].legend(loc='upper right', fontsize=8)
    axes[4].set_xlabel('t [s] (0 = first command)')
    ts = metrics.get('settling_time_s')
    fig.suptitle(f'{run.name}: settling {"none" if ts is None else f"{ts:.2f} s"}')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_comparison(path: Path, runs: list[RecordedRun]) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for run in runs:
        for ax, jm in zip(axes[:2], run.plant.joints):
            i = jm.position_index
            k = 180.0 / math.pi if run.plant.state_units[i] == 'rad' else 1.0
            ax.plot(run.t, run.x[:, i] * k, lw=1.0, label=run.name)
            ax.set_ylabel(run.plant.state_names[i])
        axes[2].plot(run.t_cmd, run.u_cmd, lw=0.8, label=run.name)
    axes[2].set_ylabel('force [N]')
    axes[2].set_xlabel('t [s] (0 = first command)')
    axes[0].legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _f(v, nd=2) -> str:
    return '—' if v is None else f'{v:.{nd}f}'


def report_table(rows: list[dict]) -> str:
    lines = ['| bag | duration [s] | settling [s] | stable | max \\|F\\| [N] | at rest std [N] | at rest max [N] | '
             'at rest TV [N/s] | commands [Hz] |', '|---|---|---|---|---|---|---|---|---|']
    for m in rows:
        lines.append(f"| {m['name']} | {m['duration_s']:.2f} | {_f(m['settling_time_s'])} | "
                     f"{'yes' if m['stable'] else 'no'} | {m['max_abs_force_n']:.2f} | "
                     f"{_f(m['force_std_at_rest_n'], 3)} | {_f(m['max_abs_force_at_rest_n'])} | "
                     f"{_f(m['tv_force_per_s_at_rest'])} | {_f(m['command_rate_hz'], 0)} |")
    return '\n'.join(lines) + '\n'


def _progress(path, done: int, total: int) -> None:
    print(f'  reading {path.name}: {100.0 * done / max(total, 1):.0f} % of {total / 1e6:.1f} MB', file=sys.stderr,
          flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='dsmfnnc-report', description=__doc__.strip().splitlines()[0])
    ap.add_argument('bags', nargs='+', metavar='BAG', help='bag directories (or .mcap files) of dsmfnnc-record')
    ap.add_argument('--out', default='report', help='output directory (default ./report)')
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f'dsmfnnc-report: cannot create {out}: {exc.strerror or exc}', file=sys.stderr)
        return 1
    runs, rows, names = [], [], set()
    for bag in args.bags:
        print(f'{bag}:', file=sys.stderr, flush=True)
        name = Path(bag).name
        k = 2
        while name in names:                      # two bags of one name (from different directories)
            name, k = f'{Path(bag).name}-{k}', k + 1
        names.add(name)
        try:
            run = RecordedRun(bag, progress=_progress)
            run.name = name
            m = run.metrics()
            d = out / name
            d.mkdir(parents=True, exist_ok=True)
            (d / 'metrics.json').write_text(json.dumps(m, indent=2))
            plot_recorded(d / 'run.png', run, m)
        except (BagError, ReportError) as exc:
            print(f'dsmfnnc-report: {exc}', file=sys.stderr)
            return 1
        except OSError as exc:
            print(f'dsmfnnc-report: {bag}: {exc.strerror or exc}', file=sys.stderr)
            return 1
        runs.append(run)
        rows.append({**m, 'name': name})
        if run.end != 'closed':
            print(f'  note: the recording was not closed (a killed recorder, a full disk: {run.end}); what came '
                  'before its end is complete', file=sys.stderr)
        print(f'  {m["joint_states"]} states, {m["commands"]} commands over {m["duration_s"]:.2f} s: settling '
              f'{_f(m["settling_time_s"])} s, at rest {_f(m["force_std_at_rest_n"], 3)} N std', file=sys.stderr)
    text = '# Recorded runs\n\n' + report_table(rows)
    if len(runs) > 1:
        plot_comparison(out / 'comparison.png', runs)
        text += '\n![comparison](comparison.png)\n'
    text += ''.join(f'\n## {r.name}\n\n![{r.name}]({r.name}/run.png)\n' for r in runs)
    (out / 'report.md').write_text(text)
    print(f'report: {out / "report.md"}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
