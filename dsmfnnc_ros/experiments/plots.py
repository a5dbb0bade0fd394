"""PNG plots of simulated runs (matplotlib, Agg backend: no screen needed)."""
from __future__ import annotations

import math

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402


def _position_axes(plant):
    return [(jm.position_index, plant.state_names[jm.position_index], plant.state_units[jm.position_index])
            for jm in plant.joints]


def _scale(unit):
    return (180.0 / math.pi, 'deg') if unit == 'rad' else (1.0, unit)


def plot_run(path: str, plant, result, title: str) -> None:
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    bands = plant.settle_bands()
    for ax, (i, name, unit) in zip(axes[:2], _position_axes(plant)):
        k, shown = _scale(unit)
        ax.plot(result.t, result.x[:, i] * k)
        if i in bands:
            for sgn in (-1, 1):
                ax.axhline(sgn * bands[i] * k, color='grey', lw=0.6, ls='--')
        ax.set_ylabel(f'{name} [{shown}]')
    axes[2].plot(result.t, result.u, label='u')
    axes[2].plot(result.t, result.signals[:, 4], lw=0.8, label='u_eq / u_FNN')
    axes[2].plot(result.t, result.signals[:, 5], lw=0.8, label='u_hit')
    axes[2].set_ylabel(f'force [{plant.input_unit}]')
    axes[2].legend(loc='upper right', fontsize=8)
    axes[3].plot(result.t, result.signals[:, 0], label='s1')
    axes[3].plot(result.t, result.signals[:, 3], label='z')
    axes[3].set_ylabel('surface')
    axes[3].legend(loc='upper right', fontsize=8)
    axes[3].set_xlabel('t [s]')
    ts = result.metrics.get('settling_time_s')
    fig.suptitle(f'{title}: settling {"none" if ts is None else f"{ts:.2f} s"}')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_comparison(path: str, plant, results: dict, title: str) -> None:
    """One figure per plant: both position states and the force for every controller."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for law, res in results.items():
        for ax, (i, name, unit) in zip(axes[:2], _position_axes(plant)):
            k, shown = _scale(unit)
            ax.plot(res.t, res.x[:, i] * k, label=law, lw=1.0)
            ax.set_ylabel(f'{name} [{shown}]')
        axes[2].plot(res.t, res.u, label=law, lw=0.8)
    axes[2].set_ylabel(f'u [{plant.input_unit}]')
    axes[2].set_xlabel('t [s]')
    axes[0].legend(loc='upper right', fontsize=8, ncol=5)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
