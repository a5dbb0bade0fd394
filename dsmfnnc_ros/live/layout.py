"""
The shipped Foxglove layout, ``config/foxglove/dsmfnnc.json``, built with the SDK's layout types.

    python -m dsmfnnc_ros.live.layout [--check] [FILE]     (from the repository's root)

Tab "Loop" plots the topics as they are on the wire (``/effort_controller/commands.data[0]``,
``/dsmfnnc_controller/signals.data[6]``, ``/joint_states.position[1]``), so the same layout opens a live
``dsmfnnc-live`` connection and a ``dsmfnnc-record`` bag (which records those topics); tab "Named (live)" plots the
named views only ``dsmfnnc-live`` serves.  Both: the diagnostics, the parameters (live: settable), the log.
The indices follow ``SIGNAL_NAMES`` and the joint order of sim_plant and can_bridge (cart first); ``--check``
fails when the file differs from what this module builds (``test/test_live.py`` runs it).
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys

from dsmfnnc_ros.control.base import SIGNAL_NAMES
from dsmfnnc_ros.live import views
from dsmfnnc_ros.params.controller import ALL_SPECS

COMMANDS = ALL_SPECS['command_topic'].default
SIGNALS = '/dsmfnnc_controller/signals'
#: relative to the repository's root, where this runs
DEFAULT_FILE = Path('config') / 'foxglove' / 'dsmfnnc.json'
#: (label, unit) of each signal plotted from the raw topic
SIGNAL_LABELS = {'s1': ('s1', ''), 's2': ('s2', ''), 'z': ('z', ''), 'u_eq': ('u_FNN', 'N'),
                 'u_hit': ('u_hit', 'N'), 'k_hat': ('K-hat', 'N'), 'theta_norm': ('|Theta|', 'N'), 'u': ('u', 'N')}


def signal_path(name: str) -> str:
    return f'{SIGNALS}.data[{SIGNAL_NAMES.index(name)}]'


def build_layout() -> str:
    """Return the layout as JSON text (the SDK's layout format, version 1)."""
    import foxglove.layouts as fl

    def series(path: str, label: str) -> fl.PlotSeries:
        return fl.PlotSeries(value=path, label=label, enabled=True, timestamp_method='receiveTime')

    def plot(title: str, paths, y_label: str) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=paths, show_legend=True, legend_display='top', time_window_mode='sliding',
            following_view_width=10.0, y_axis_label=y_label))

    def sig(name: str):
        label, unit = SIGNAL_LABELS[name]
        return series(signal_path(name), f'{label} ({unit})' if unit else label)

    def split(direction: str, *items, proportions=None) -> fl.SplitContainer:
        return fl.SplitContainer(direction=direction, items=[
            fl.SplitItem(proportion=p, content=c) for p, c in zip(proportions or [1] * len(items), items)])

    side = split(
        'column',
        fl.DiagnosticsSummaryPanel(title='Diagnostics', config=fl.DiagnosticsSummaryConfig(
            topic_to_render='/diagnostics', sort_by_level=True, seconds_until_stale=5.0)),
        fl.ParametersPanel(title='Parameters (live: set through the controller)'),
        fl.LogPanel(title='Log', config=fl.LogConfig(topic_to_render='/rosout')),
        proportions=[1, 2, 1])
    loop = split(
        'column',
        plot('Force (N)', [series(f'{COMMANDS}.data[0]', 'force commanded (N)'), sig('u_eq'), sig('u_hit')], 'N'),
        plot('Sliding surfaces', [sig('s1'), sig('s2'), sig('z')], 's'),
        plot('Adaptation (N)', [sig('k_hat'), sig('theta_norm')], 'N'),
        plot('Cart x (m)', [series('/joint_states.position[0]', 'x (m)')], 'm'),
        plot('Wedge theta (rad)', [series('/joint_states.position[1]', 'theta (rad)')], 'rad'))
    named = split(
        'column',
        plot('Force (N)', [series(f'{views.FORCE_VIEW}.force_n', 'force_n'),
                           series(f'{views.SIGNALS_VIEW}.u_eq_n', 'u_eq_n'),
                           series(f'{views.SIGNALS_VIEW}.u_hit_n', 'u_hit_n')], 'N'),
        plot('Sliding surfaces', [series(f'{views.SIGNALS_VIEW}.{n}', n) for n in ('s1', 's2', 'z')], 's'),
        plot('K-hat (N)', [series(f'{views.SIGNALS_VIEW}.k_hat_n', 'k_hat_n'),
                           series(f'{views.SIGNALS_VIEW}.theta_norm_n', 'theta_norm_n')], 'N'),
        plot('Cart x (m)', [series(f'{views.STATE_VIEW}.x_m', 'x_m')], 'm'),
        plot('Wedge theta (deg)', [series(f'{views.STATE_VIEW}.theta_deg', 'theta_deg')], 'deg'))
    layout = fl.Layout(content=split(
        'row',
        fl.TabContainer(tabs=[fl.TabItem(title='Loop', content=loop), fl.TabItem(title='Named (live)', content=named)]),
        side, proportions=[2, 1]))
    return layout.to_json()


def main(argv=None) -> int:
    import json
    ap = argparse.ArgumentParser(prog='python -m dsmfnnc_ros.live.layout', description=__doc__.strip().splitlines()[0])
    ap.add_argument('file', nargs='?', default=str(DEFAULT_FILE))
    ap.add_argument('--check', action='store_true', help='fail when FILE is not what this module builds')
    a = ap.parse_args(argv)
    text = json.dumps(json.loads(build_layout()), indent=2) + '\n'
    path = Path(a.file)
    if a.check:
        if not path.exists() or path.read_text() != text:
            print(f'{path}: not the layout dsmfnnc_ros.live.layout builds; run it without --check', file=sys.stderr)
            return 1
        return 0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
