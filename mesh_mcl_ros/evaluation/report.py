"""Files of an evaluation run: results.json, tables.md (laid out like the paper's Tables I and
II, plus the recovery table), config.yaml (the resolved config) and a README.md naming the
command that produced the folder."""

from __future__ import annotations

import csv
import gzip
import json
from pathlib import Path
from typing import Any

import numpy as np

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.evaluation.methods import METHOD_LABELS, SEARCH_METHOD
from mesh_mcl_ros.evaluation.sequences import storey_of, storeys
from mesh_mcl_ros.metrics import RIGHT_STOREY_KEY

#: Decimals in tables.md (the paper prints two).
TABLE_DECIMALS = 2
#: Key of the mean-error column in a metrics row (DESIGN.md).
ERROR_KEY = 'mean_error_m'
#: Method whose beta is mapped in Fig. 5, first present wins (only the confidence model has a
#: beta that varies).
FIG5_PREFERENCE = ('decoder_conf', 'decoder', 'diffusion', 'scancontext', 'random')


#: Per-step file of an evaluation folder (``write_walks``).
WALKS_FILE = 'walks.csv.gz'
#: Its columns, in order.
WALKS_COLUMNS = ('mode', 'method', 'walk', 'step', 'truth_x', 'truth_y', 'truth_z', 'est_x',
                 'est_y', 'est_z', 'error_m', 'yaw_error_deg', 'beta', 'truth_storey',
                 'est_storey')

#: MCL rows also carry the heading error (issue 11): key -> column header.
YAW_KEYS = {'median_yaw_error_deg': 'Yaw median [deg] ↓', 'p90_yaw_error_deg': 'Yaw p90 [deg] ↓'}


def _label(method: str) -> str:
    if method.endswith('+map'):    # evaluate.MAP_SUFFIX: the map-mode filter's rows
        return f'{METHOD_LABELS.get(method[:-4], method[:-4])} + map likelihood + registration'
    return METHOD_LABELS.get(method, method)


def _fmt(value: Any) -> str:
    if value is None:
        return '-'
    return f'{float(value):.{TABLE_DECIMALS}f}'


def _column_names(rows: dict[str, dict[str, float]]) -> list[str]:
    """Metric keys in the order the rows carry them (recalls by radius, then the error)."""
    first = next(iter(rows.values()))
    return list(first)


def _best(values: list[Any], key: str) -> Any:
    """Best value of a column: lowest error, highest recall (None when nothing is defined or
    every row shows the same value, so nothing is bold)."""
    vals = [round(v, TABLE_DECIMALS) for v in values if v is not None]
    if len(set(vals)) < 2:
        return None
    return min(vals) if key == ERROR_KEY or key in YAW_KEYS else max(vals)


def _cell(value: Any, best: Any) -> str:
    text = _fmt(value)
    if value is not None and best is not None and round(value, TABLE_DECIMALS) == \
            round(best, TABLE_DECIMALS):
        return f'**{text}**'
    return text


def _header_name(key: str) -> str:
    if key in YAW_KEYS:
        return YAW_KEYS[key]
    if key == RIGHT_STOREY_KEY:
        return 'Right storey ↑'
    if key == ERROR_KEY:
        return 'Error [m] ↓'
    return key.replace('recall@', 'Recall@') + ' m ↑'


def place_recognition_table(pr: dict[str, dict[str, float]], dataset: str) -> str:
    """Markdown Table I: one row per method, recalls and mean error of the MAP estimate."""
    keys = _column_names(pr)
    lines = ['| Dataset | Model | ' + ' | '.join(_header_name(k) for k in keys) + ' |',
             '|---|---|' + '---:|' * len(keys)]
    best = {k: _best([row[k] for row in pr.values()], k) for k in keys}
    for i, (method, row) in enumerate(pr.items()):
        cells = ' | '.join(_cell(row[k], best[k]) for k in keys)
        lines.append(f'| {dataset if i == 0 else ""} | {_label(method)} | {cells} |')
    return '\n'.join(lines)


def mcl_table(cont: dict[str, dict[str, float]], reinit: dict[str, dict[str, float]],
              dataset: str) -> str:
    """Markdown Table II: per metric a Cont. and a Reinit column, one row per method."""
    keys = _column_names(cont)
    head = ' | '.join(f'{_header_name(k)} Cont. | {_header_name(k)} Reinit' for k in keys)
    lines = [f'| Dataset | Model | {head} |', '|---|---|' + '---:|' * (2 * len(keys))]
    # the best of the paper-filter rows and the best of the map-mode (+map) rows, apart: the
    # former are the ones comparable with the paper, and the map rows would outshine them all
    best = {(k, mode, mapped): _best([rows[m][k] for m in rows if _mapped(m) == mapped], k)
            for k in keys for mode, rows in (('c', cont), ('r', reinit))
            for mapped in (False, True)}
    for i, method in enumerate(cont):
        g = _mapped(method)
        cells = ' | '.join(f'{_cell(cont[method][k], best[(k, "c", g)])} | '
                           f'{_cell(reinit[method][k], best[(k, "r", g)])}' for k in keys)
        lines.append(f'| {dataset if i == 0 else ""} | {_label(method)} | {cells} |')
    return '\n'.join(lines)


def _mapped(method: str) -> bool:
    """Whether a results key is a map-mode row (``METHOD+map``)."""
    return method.endswith('+map')


def recovery_table(recovery: dict[str, dict[str, dict]], dataset: str) -> str:
    """Markdown recovery table: recovered fraction and mean steps, with / without injection."""
    lines = ['| Dataset | Model | Recovered w/ injection ↑ | Steps w/ injection ↓ | '
             'Recovered w/o injection | Steps w/o injection |',
             '|---|---|---:|---:|---:|---:|']
    for i, (method, runs) in enumerate(recovery.items()):
        w, wo = runs['with_injection'], runs['without_injection']
        lines.append(f'| {dataset if i == 0 else ""} | {_label(method)} | '
                     f'{_fmt(w["recovered_fraction"])} | {_fmt(w["mean_steps"])} | '
                     f'{_fmt(wo["recovered_fraction"])} | {_fmt(wo["mean_steps"])} |')
    return '\n'.join(lines)


def search_lines(search: dict | None) -> list[str]:
    """The paragraph on the single-scan search's own figures (``meta.search``), if it ran."""
    if not search:
        return []
    med = search.get('median_s')
    return [f'{_label(SEARCH_METHOD)}: {search["searches"]} scans searched (every '
            f'(re-)initialisation, and again after `locate.seed_retry_updates` lost updates), '
            f'{search["failures"]} failed, {"?" if med is None else f"{med:.1f}"} s median a '
            f'search; the best hypothesis of the searched scan within 0.25 m of the truth for '
            f'{_fmt(search.get("within_0.25m"))} of them, within 1 m for '
            f'{_fmt(search.get("within_1m"))}. It has no MoG: no place-recognition row (a '
            "search per query would take hours) and no row with the paper's filter.", '']


def tables_markdown(results: dict[str, Any], dataset: str) -> str:
    """The whole tables.md text for a results object (``EvaluationResult.to_json()``)."""
    meta = results.get('meta', {})
    rec = meta.get('recovery', {})
    parts = [
        f'# Evaluation on {dataset}', '',
        f'{meta.get("num_trajectories", "?")} query trajectories, {meta.get("num_queries", "?")}'
        f' scans at {meta.get("rate_hz", "?")} Hz, as-built level '
        f'`{meta.get("as_built", "?")}`, seed {meta.get("seed", "?")}.', '',
        '## Table I: place recognition', '',
        'Recall: fraction of maximum-likelihood positions within the radius.', '',
        place_recognition_table(results['place_recognition'], dataset), '',
        '## Table II: Monte Carlo localization', '',
        '*Continuous*: initialised once, scored every step. *Reinit*: re-initialised every '
        f'{meta.get("reinit_every", 10)} steps, scored at the last step of each segment.', '',
        mcl_table(results['mcl']['continuous'], results['mcl']['reinit'], dataset), '',
        *search_lines(meta.get('search')),
        '## Recovery from mode collapse', '',
        f'All particles forced onto a wrong pose; recovered = the estimate gets within '
        f'{rec.get("radius_m", "?")} m and stays there to the end of the '
        f'{rec.get("budget_steps", "?")}-step budget ({rec.get("trials", "?")} trials; '
        f'injection k = {rec.get("inject_k", "?")}, in map mode `filter.map_inject_k`'
        + (' and the storey hedge' if (meta.get('map_inject_storeys') or 0) > 0 else '')
        + ('; for the single-scan search, which has nothing to inject, a new search after '
           '`locate.seed_retry_updates` lost updates' if meta.get('search') else '')
        + '; map-mode estimates without the registration). Steps: mean over the recovered '
        'trials only.', '',
        recovery_table(results['recovery'], dataset), '',
    ]
    missing = meta.get('missing') or {}
    if missing:
        parts += ['## Not evaluated', ''] + [f'- {m}: {why}' for m, why in missing.items()]
        parts.append('')
    return '\n'.join(parts)


def readme_markdown(command: str, results: dict[str, Any], pngs: list[str]) -> str:
    """README.md of the output folder: the command that produced it and what each file is."""
    lines = [
        '# mesh-mcl evaluation run', '',
        'Produced by:', '', '```', command, '```', '',
        '- `results.json`: the figures (same object as `--json` on stdout)',
        '- `tables.md`: the paper’s Tables I and II and the recovery table',
        '- `config.yaml`: the resolved configuration of the run',
    ]
    lines += [f'- `{p}`: every scored step of every method and mode (place recognition, '
              'Continuous, Reinit): truth, estimate, error, heading error, beta, storeys'
              if p == WALKS_FILE else f'- `{p}`' for p in pngs]
    lines += ['', f'Methods: {", ".join(results["meta"].get("methods", []))}.']
    missing = results['meta'].get('missing') or {}
    if missing:
        lines.append(f'Not evaluated: {", ".join(missing)} (see tables.md).')
    return '\n'.join(lines) + '\n'


def write_outputs(out_dir: str | Path, results: dict[str, Any], cfg: Config, command: str,
                  dataset: str, pngs: list[str]) -> list[Path]:
    """Write results.json, tables.md, config.yaml and README.md into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / 'results.json', out / 'tables.md', out / 'config.yaml', out / 'README.md']
    files[0].write_text(json.dumps(results, indent=2) + '\n')
    files[1].write_text(tables_markdown(results, dataset))
    cfg.dump(files[2])
    files[3].write_text(readme_markdown(command, results, pngs))
    return files


def write_plots(out_dir: str | Path, result, building, cfg: Config) -> list[str]:
    """The run's PNGs (names relative to ``out_dir``): ``beta_error_<method>.png`` (Fig. 5) for
    the confidence model (else the first MoG model), ``particles_storey<j>.png`` per storey
    the queries visit (Continuous-mode snapshots), ``recall_curves.png`` and ``walk_errors.png``
    (the snapshot method's Continuous error per step and walk, wrong storeys marked)."""
    from mesh_mcl_ros.plots import eval_plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mesh = building.mesh_map.to_trimesh()
    heights = storeys(building)
    spacing = cfg.floors.grid_spacing_m
    height = cfg.poses.height_mean_m
    names = []
    fig5 = next((m for m in FIG5_PREFERENCE if m in result.methods),
                result.methods[0] if result.methods else None)
    if fig5 is not None:  # a single-scan search alone has no place-recognition row
        ids = storey_of(result.queries, heights, height)
        eval_plots.plot_beta_error_map(
            out / f'beta_error_{fig5}.png', mesh, building.floor_points, heights,
            result.queries, ids, result.place_errors[fig5], result.betas[fig5], _label(fig5),
            cfg.eval.plot_error_max_m, spacing)
        names.append(f'beta_error_{fig5}.png')
    snaps = result.continuous[result.snapshot_method].snapshots
    for j, (s, steps) in sorted(result.snapshot_plan.items()):
        shots = [shot for shot in snaps.get(s, []) if shot.step in steps]
        name = f'particles_storey{j}.png'
        eval_plots.plot_particle_snapshots(out / name, mesh, building.floor_points,
                                           float(heights[j]), result.sequences[s].truth[:, :3],
                                           shots, _label(result.snapshot_method), spacing)
        names.append(name)
    eval_plots.plot_recall_curves(
        out / 'recall_curves.png',
        {'place recognition': result.place_errors,
         'MCL continuous': {m: r.all_errors() for m, r in result.continuous.items()},
         'MCL reinit': {m: r.all_errors() for m, r in result.reinit.items()}},
        {m: _label(m) for m in [*result.methods, *result.continuous]}, cfg.eval.recall_radii_m)
    names.append('recall_curves.png')
    walks = walk_errors(result)
    if walks:
        eval_plots.plot_walk_errors(out / 'walk_errors.png', walks,
                                    {m: _label(m) for m in walks}, cfg.eval.plot_error_max_m)
        names.append('walk_errors.png')
    return names


def walk_rows(result):
    """Rows of :data:`WALKS_COLUMNS`, one per scored step: place recognition (every query;
    ``beta`` where the method has one, no heading error), then the Continuous and Reinit runs
    of every method that kept its estimates. ``walk`` is 0-based, ``step`` 1-based, storeys
    index ``result.floor_heights`` (empty without storeys)."""
    h = result.floor_heights
    multi = h is not None and len(np.asarray(h).reshape(-1)) >= 2

    def storey(xyz: np.ndarray) -> list:
        return storey_of(xyz, h, result.sensor_height_m).tolist() if multi \
            else [''] * len(xyz)

    def fmt(v) -> str:
        return '' if v is None or not np.isfinite(float(v)) else f'{float(v):.4f}'

    lengths = [len(seq) for seq in result.sequences]
    walk = np.repeat(np.arange(len(lengths)), lengths)
    step = np.concatenate([np.arange(1, n + 1) for n in lengths]) if lengths \
        else np.empty(0, int)
    truths = np.asarray(result.queries, float)
    for m, est in result.places.items():
        est = np.asarray(est, float)
        beta = result.betas.get(m)
        for i, (ts, es) in enumerate(zip(storey(truths), storey(est))):
            yield ('place', m, int(walk[i]), int(step[i]), *map(fmt, truths[i]),
                   *map(fmt, est[i]), fmt(result.place_errors[m][i]), '',
                   fmt(None if beta is None else beta[i]), ts, es)
    for mode, runs in (('continuous', result.continuous), ('reinit', result.reinit)):
        for m, run in runs.items():
            if len(run.estimates) != len(run.errors):
                continue
            for w, (steps, errors, est, tru) in enumerate(zip(run.steps, run.errors,
                                                              run.estimates, run.truths)):
                yaw = run.yaw_errors[w] if w < len(run.yaw_errors) else [None] * len(steps)
                for k, (ts, es) in enumerate(zip(storey(tru), storey(est))):
                    yield (mode, m, w, int(steps[k]), *map(fmt, tru[k]), *map(fmt, est[k]),
                           fmt(errors[k]), fmt(yaw[k]), '', ts, es)


def write_walks(out_dir: str | Path, result) -> str:
    """Write :data:`WALKS_FILE` (gzipped CSV, :func:`walk_rows`) into ``out_dir``; returns
    its name. Read it with ``pandas.read_csv`` or ``numpy.genfromtxt(..., names=True,
    delimiter=',', dtype=None)``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with gzip.open(out / WALKS_FILE, 'wt', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(WALKS_COLUMNS)
        writer.writerows(walk_rows(result))
    return WALKS_FILE


def walk_errors(result) -> dict[str, list]:
    """``{method: [(steps, errors, wrong_storey) per walk]}`` of the Continuous runs of the
    snapshot method, its map-mode row and the single-scan search's
    (``plots.eval_plots.plot_walk_errors``); empty when the runs kept no estimates. Storeys
    as in the ``right_storey`` column (``result.floor_heights``,
    ``result.sensor_height_m``)."""
    h = result.floor_heights
    out = {}
    snap = result.snapshot_method.removesuffix('+map')
    for m in dict.fromkeys((snap, f'{snap}+map', f'{SEARCH_METHOD}+map')):
        run = result.continuous.get(m)
        if run is None or len(run.estimates) != len(run.errors):
            continue
        out[m] = [(steps, errors,
                   np.zeros(len(errors), bool) if h is None else
                   storey_of(est, h, result.sensor_height_m)
                   != storey_of(truth, h, result.sensor_height_m))
                  for steps, errors, est, truth in zip(run.steps, run.errors, run.estimates,
                                                       run.truths)]
    return out
