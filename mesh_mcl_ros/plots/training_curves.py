"""Learning curves of several training runs against wall-clock minutes (docs/training/).

``python -m mesh_mcl_ros.plots.training_curves --run NAME=DIR/train_log.csv ... --out PNG``
draws validation Recall@1 m and mean error of every run's ``train_log.csv`` (the trainer's
per-epoch log) against the cumulative training time, so recipes with different step costs
compare at equal compute. A run's ``--offset-min NAME=M`` adds time spent before its first
step (e.g. building the scan cache).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a ``train_log.csv`` as float arrays (missing values: NaN)."""
    with open(path, newline='') as f:
        rows = list(csv.DictReader(f))
    keys = rows[0].keys() if rows else []
    out = {}
    for k in keys:
        out[k] = np.array([float(r[k]) if r.get(k) not in (None, '') else np.nan
                           for r in rows])
    return out


#: Height (inches) added under the panels per row of a shared legend.
LEGEND_ROW_IN = 0.25


def plot_runs(runs: dict[str, str | Path], out: str | Path,
              offsets_min: dict[str, float] | None = None,
              legend_columns: int | None = None) -> Path:
    """One PNG with two panels (validation Recall@1 m, mean error) over wall-clock minutes.

    ``legend_columns``: one legend under both panels in that many columns (for many runs,
    which a legend inside each panel would cover); ``None``: a legend inside each panel."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    offsets_min = offsets_min or {}
    rows = 0 if legend_columns is None else -(-len(runs) // legend_columns)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4 + rows * LEGEND_ROW_IN))
    # ten colours repeat from the eleventh run on: then twenty
    colours = plt.get_cmap('tab10' if len(runs) <= 10 else 'tab20').colors
    for i, (name, path) in enumerate(runs.items()):
        log = read_log(path)
        minutes = offsets_min.get(name, 0.0) + np.cumsum(log['seconds']) / 60.0
        style = dict(marker='o', label=name, color=colours[i % len(colours)])
        ax1.plot(minutes, log['val_recall@1'], **style)
        ax2.plot(minutes, log['val_mean_error_m'], **style)
    ax1.set_ylabel('validation Recall@1 m (MAP)')
    ax1.set_ylim(0, 1)
    ax2.set_ylabel('validation mean error (m)')
    for ax in (ax1, ax2):
        ax.set_xlabel('wall-clock training time (min), 2 CPU cores')
        ax.grid(True, alpha=0.3)
        if legend_columns is None:
            ax.legend(fontsize=8)
    if legend_columns is None:
        fig.tight_layout()
    else:
        handles, labels = ax1.get_legend_handles_labels()
        bottom = (rows * LEGEND_ROW_IN + 0.1) / fig.get_figheight()
        fig.legend(handles, labels, loc='lower center', ncol=legend_columns, fontsize=8,
                   frameon=False)
        fig.tight_layout(rect=(0, bottom, 1, 1))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _pairs(items: list[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        if '=' not in item:
            raise SystemExit(f'{what} must be NAME=VALUE, got "{item}"')
        k, v = item.split('=', 1)
        out[k] = v
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--run', action='append', required=True, metavar='NAME=CSV')
    p.add_argument('--offset-min', action='append', default=[], metavar='NAME=MIN')
    p.add_argument('--out', required=True, metavar='PNG')
    args = p.parse_args(argv)
    offsets = {k: float(v) for k, v in _pairs(args.offset_min, '--offset-min').items()}
    print(plot_runs(_pairs(args.run, '--run'), args.out, offsets))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
