"""The project's results page: our evaluations next to the paper's Tables I and II.

``python -m mesh_mcl_ros.evaluation.results_page --run hall=DIR --run apartment=DIR ...
--out docs/results/README.md`` reads each ``DIR/results.json`` (``mesh-mcl evaluate --out``;
``--add NAME=DIR``: more methods for the run NAME, evaluated on the same queries in another
call, :mod:`mesh_mcl_ros.evaluation.merge`) and, when given, the training logs
(``--train NAME=train_log.csv``: minutes per model, and with ``--curves PNG`` their learning
curves in one figure), and writes one Markdown page: first the runs named ``--current NAME``
(where the project stands, with the bar verdict), then every run's headline figure, then per
world the paper's rows of the matching dataset (Hilti <-> hall, Apartment <-> apartment,
Stairwell <-> stairwell, Aesch <-> site) above ours, the commands that regenerate ours, and
the figures the evaluation wrote; the command that wrote the page comes last.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path
import shlex
import sys

from mesh_mcl_ros.evaluation.merge import MergeError, merge_results
from mesh_mcl_ros.evaluation.methods import METHOD_LABELS, METHOD_ORDER as PAPER_METHOD_ORDER
from mesh_mcl_ros.evaluation.methods import SEARCH_METHOD
from mesh_mcl_ros.evaluation.report import search_lines
from mesh_mcl_ros.metrics import RIGHT_STOREY_KEY

#: The paper's dataset for each benchmark world (``worlds.WORLDS``).
PAPER_DATASET = {'hall': 'Hilti', 'apartment': 'Apartment', 'stairwell': 'Stairwell',
                 'site': 'Aesch'}
#: Model rows in the order of the paper's tables, then ours beyond the paper (``locate``:
#: ``mesh-mcl evaluate --locate``, the filter seeded by the single-scan search, no model);
#: the names of the harness's tables.
METHOD_ORDER = (*PAPER_METHOD_ORDER, SEARCH_METHOD)
METHOD_NAMES = METHOD_LABELS
#: Paper Table I (place recognition): Recall@4, @2, @1, @0.5 m, mean error (m).
PAPER_TABLE1 = {
    'Hilti': {'random': (0.13, 0.03, 0.00, 0.00, 9.19),
              'scancontext': (0.39, 0.24, 0.12, 0.02, 7.49),
              'diffusion': (0.70, 0.49, 0.23, 0.05, 4.15),
              'decoder': (0.58, 0.43, 0.25, 0.07, 5.00),
              'decoder_conf': (0.68, 0.60, 0.47, 0.20, 4.53)},
    'Apartment': {'random': (0.22, 0.06, 0.01, 0.00, 6.68),
                  'scancontext': (0.24, 0.10, 0.07, 0.02, 6.33),
                  'diffusion': (0.93, 0.74, 0.50, 0.18, 1.73),
                  'decoder': (0.89, 0.72, 0.60, 0.39, 1.76),
                  'decoder_conf': (0.91, 0.79, 0.71, 0.50, 1.53)},
    'Stairwell': {'random': (0.15, 0.04, 0.01, 0.00, 7.33),
                  'scancontext': (0.52, 0.39, 0.29, 0.14, 4.15),
                  'diffusion': (0.64, 0.55, 0.38, 0.17, 3.18),
                  'decoder': (0.72, 0.60, 0.52, 0.34, 2.66),
                  'decoder_conf': (0.81, 0.63, 0.57, 0.42, 2.07)},
    'Aesch': {'random': (0.02, 0.01, 0.00, 0.00, 15.53),
              'scancontext': (0.08, 0.03, 0.01, 0.00, 13.33),
              'diffusion': (0.51, 0.27, 0.10, 0.02, 6.10),
              'decoder': (0.55, 0.33, 0.15, 0.03, 6.48),
              'decoder_conf': (0.53, 0.37, 0.19, 0.05, 6.60)},
}
#: Paper Table II (MCL): (Continuous, Reinit) pairs of Recall@4, @2, @1, @0.5 m, error (m).
PAPER_TABLE2 = {
    'Hilti': {'scancontext': ((0.57, 0.69), (0.29, 0.54), (0.29, 0.38), (0.00, 0.15),
                              (5.56, 5.92)),
              'diffusion': ((0.88, 0.78), (0.75, 0.33), (0.43, 0.22), (0.18, 0.11), (2.46, 3.02)),
              'decoder': ((0.93, 0.89), (0.92, 0.67), (0.49, 0.44), (0.13, 0.11), (1.54, 2.57)),
              'decoder_conf': ((0.99, 0.89), (0.99, 0.89), (0.91, 0.89), (0.56, 0.56),
                               (0.64, 1.48))},
    'Apartment': {'scancontext': ((0.80, 0.52), (0.30, 0.24), (0.00, 0.00), (0.00, 0.00),
                                  (3.29, 4.07)),
                  'diffusion': ((0.95, 0.93), (0.86, 0.76), (0.69, 0.69), (0.34, 0.28),
                                (1.31, 1.20)),
                  'decoder': ((0.96, 0.93), (0.85, 0.79), (0.81, 0.72), (0.57, 0.52),
                              (0.96, 1.31)),
                  'decoder_conf': ((0.99, 1.00), (0.91, 0.90), (0.86, 0.85), (0.78, 0.75),
                                   (0.57, 0.90))},
    'Stairwell': {'scancontext': ((0.63, 0.30), (0.13, 0.04), (0.13, 0.04), (0.00, 0.00),
                                  (3.97, 4.63)),
                  'diffusion': ((0.70, 0.65), (0.62, 0.61), (0.51, 0.52), (0.20, 0.17),
                                (2.62, 2.82)),
                  'decoder': ((0.85, 0.78), (0.67, 0.60), (0.61, 0.57), (0.40, 0.39),
                              (1.78, 2.07)),
                  'decoder_conf': ((0.93, 0.74), (0.83, 0.65), (0.73, 0.61), (0.48, 0.52),
                                   (1.25, 1.62))},
    'Aesch': {'scancontext': ((0.04, 0.03), (0.00, 0.00), (0.00, 0.00), (0.00, 0.00),
                              (9.04, 10.13)),
              'diffusion': ((0.58, 0.49), (0.34, 0.32), (0.14, 0.15), (0.03, 0.03),
                            (5.66, 6.57)),
              'decoder': ((0.68, 0.66), (0.53, 0.46), (0.33, 0.24), (0.13, 0.07),
                          (4.00, 5.76)),
              'decoder_conf': ((0.70, 0.62), (0.53, 0.47), (0.42, 0.32), (0.14, 0.15),
                               (4.44, 5.96))},
}
RADII = ('4', '2', '1', '0.5')
#: The project's bar (issue 13) on the confidence decoder's MCL Continuous Recall@1 m.
BARS = {'hall': 0.95, 'apartment': 0.90, 'stairwell': 0.85, 'site': 0.70, 'fzk_haus': 0.90}
#: The as-built variant the bars are set for (issue 13); other variants show no bar.
BARS_AS_BUILT = 'light'


def summary(runs: dict[str, dict], verdict: bool = False) -> list[str]:
    """The headline table: the confidence decoder's MCL Continuous Recall@1 m per world, with
    the paper's filter and in map mode, next to the bar, the paper and the other learned /
    hand-crafted methods (the ablation: diffusion head, decoder without the gate), and the
    localizer without a model (``--locate``: seeded by the single-scan search, map mode).
    ``verdict`` adds a last column saying which of the two filters meets the bar."""
    out = ['| world | as-built | paper filter | map mode + registration | bar | paper (dataset) | '
           'ScanContext++ / Diffusion / Decoder (paper filter) | '
           'right storey (paper filter / map) | no model: search + map |'
           + (' bar met by |' if verdict else ''),
           '|---|---|---:|---:|---:|---:|---:|---:|---:|' + ('---|' if verdict else '')]
    for name, r in runs.items():
        # a mesh run (an IFC) has no world: its row name's first word names the building
        world = r['meta'].get('world') or name.split(',')[0].split(' (')[0]
        as_built = r['meta'].get('as_built')
        bar = BARS.get(name, BARS.get(world)) if as_built == BARS_AS_BUILT else None
        cont = r['mcl']['continuous']
        get = (lambda m: _f(cont[m]['recall@1']) if m in cont else '–')
        # one storey, or an evaluation older than the key: no column value
        storey = (lambda m: _f(cont[m].get(RIGHT_STOREY_KEY)) if m in cont else '–')
        dataset = PAPER_DATASET.get(world)
        paper = PAPER_TABLE2.get(dataset, {}).get('decoder_conf')
        out.append(f'| {name} | {as_built or "none"} | {get("decoder_conf")} | '
                   f'{get("decoder_conf+map")} | {_f(bar)} | '
                   + (f'{_f(paper[2][0])} ({dataset})' if paper else '–')
                   + f' | {get("scancontext")} / {get("diffusion")} / {get("decoder")} | '
                   + f'{storey("decoder_conf")} / {storey("decoder_conf+map")} | '
                   + f'{get("locate+map")} |'
                   + (f' {bar_met(cont, bar)} |' if verdict else ''))
    return out


def bar_met(continuous: dict, bar: float | None) -> str:
    """Which filter's confidence-decoder row reaches ``bar`` (MCL Continuous Recall@1 m):
    'both', 'map mode', 'paper filter', 'neither', or '–' (no bar, no such row)."""
    if bar is None or 'decoder_conf' not in continuous:
        return '–'
    paper = continuous['decoder_conf']['recall@1'] >= bar
    mapped = continuous.get('decoder_conf+map', {}).get('recall@1', -1.0) >= bar
    return {(True, True): 'both', (False, True): 'map mode', (True, False): 'paper filter',
            (False, False): 'neither'}[(paper, mapped)]


def _f(x) -> str:
    return '–' if x is None else f'{x:.2f}'


def table1(name: str, results: dict, world: str | None = None) -> list[str]:
    """Markdown rows of Table I for one run ``name`` of ``world`` (default ``name``): the
    paper's dataset, then ours."""
    dataset = PAPER_DATASET.get(world or name)
    head = ['| | Model | R@4 m | R@2 m | R@1 m | R@0.5 m | R@0.25 m | Error [m] |',
            '|---|---|---:|---:|---:|---:|---:|---:|']
    rows = []
    for m in METHOD_ORDER:
        if dataset and m in PAPER_TABLE1.get(dataset, {}):
            p = PAPER_TABLE1[dataset][m]
            rows.append(f'| paper ({dataset}) | {METHOD_NAMES[m]} | '
                        + ' | '.join(_f(v) for v in p[:4]) + f' | – | {_f(p[4])} |')
    for m in METHOD_ORDER:
        r = results['place_recognition'].get(m)
        if r is not None:
            rows.append(f'| **ours ({name})** | {METHOD_NAMES[m]} | '
                        + ' | '.join(_f(r.get(f'recall@{k}')) for k in RADII + ('0.25',))
                        + f' | {_f(r.get("mean_error_m"))} |')
    return head + rows


def table2(name: str, results: dict, world: str | None = None) -> list[str]:
    """Markdown rows of Table II for one world (Continuous / Reinit), the paper's first; our
    map-mode rows (``+map``) after the paper's methods; ``world`` as in :func:`table1`."""
    dataset = PAPER_DATASET.get(world or name)
    head = ['| | Model | R@4 m C / R | R@2 m C / R | R@1 m C / R | R@0.5 m C / R | '
            'R@0.25 m C / R | Error [m] C / R | Yaw median [deg] C / R |',
            '|---|---|---:|---:|---:|---:|---:|---:|---:|']
    rows = []
    for m in METHOD_ORDER:
        if dataset and m in PAPER_TABLE2.get(dataset, {}):
            p = PAPER_TABLE2[dataset][m]
            rows.append(f'| paper ({dataset}) | {METHOD_NAMES[m]} | '
                        + ' | '.join(f'{_f(c)} / {_f(r)}' for c, r in p[:4])
                        + f' | – | {_f(p[4][0])} / {_f(p[4][1])} | – |')
    cont, reinit = results['mcl']['continuous'], results['mcl']['reinit']
    for m in _ordered(cont):
        c, r = cont[m], reinit.get(m, {})
        label = _row_name(m)
        cells = [f'{_f(c.get(f"recall@{k}"))} / {_f(r.get(f"recall@{k}"))}'
                 for k in RADII + ('0.25',)]
        cells.append(f'{_f(c.get("mean_error_m"))} / {_f(r.get("mean_error_m"))}')
        cells.append(f'{_f(c.get("median_yaw_error_deg"))} / '
                     f'{_f(r.get("median_yaw_error_deg"))}')
        rows.append(f'| **ours ({name})** | {label} | ' + ' | '.join(cells) + ' |')
    return head + rows


def training_minutes(log_csv: Path) -> float:
    """Wall-clock minutes of a training run (sum of its ``train_log.csv`` seconds)."""
    with open(log_csv, newline='') as fh:
        return sum(float(row['seconds']) for row in csv.DictReader(fh)) / 60.0


#: What "reproducible" means here, measured (2026-12-21).
REPRODUCIBILITY = (
    'Same code, same machine: the same numbers to the last digit. Across machines they move: '
    'the apartment command below, rerun on 2026-12-21 on a 2-core machine whose CPU has no '
    'native bf16 (AVX2 only, so `model.inference_precision: auto` ran the encoder in fp32, '
    'where these rows ran it in bf16), gave decoder_conf MCL Continuous 0.91 / 0.94 (paper '
    'filter / map mode; this page: 0.92 / 0.93) and Reinit 0.85 / 0.83 (0.80 / 0.83); the '
    'code of 2026-12-15 that wrote these rows gave exactly the same new numbers on that '
    "machine. The simulation differs too (the random baseline's place-recognition error, "
    'which involves no network, moves in its fourth digit, and the ScanContext++ row, which '
    "involves none either, moves from 0.35 to 0.30 in MCL Continuous between this page's "
    'two apartment machines). Read differences of up to about 0.05 between machines as '
    'noise; the spread between filter seeds on one machine is as large '
    '(docs/studies/beam_focus). Measured again on 2026-12-23 between a 2-core AVX2 machine '
    'and a 2-core AVX-512 one: the baselines of the stairwell came out equal in every recall '
    '(errors to 3e-11 relative), those of the site in every row but ScanContext++ in map '
    'mode, Continuous (0.6117 against 0.615, 2 of 600 steps; the same commit gives 0.615 on '
    'the second machine). Runs are joined (`--add`) only where the shared rows agree.')


#: Columns of the learning-curve figure's legend (one entry per training log).
CURVES_LEGEND_COLUMNS = 3


def page(runs: dict[str, Path], trains: dict[str, Path], links: dict[str, str],
         command: str = '', curves: str = '', extras: dict[str, list[Path]] | None = None,
         current: list[str] | None = None) -> str:
    """The whole Markdown page (see the module docstring); ``command`` is the one that
    wrote it (printed at the end), ``curves`` the learning-curve figure's path relative to
    the page, ``extras`` more evaluation folders per run whose methods join its tables
    (:func:`~mesh_mcl_ros.evaluation.merge.merge_results`: same queries, checked),
    ``current`` the runs that say where the project stands (one per world and variant, with
    today's defaults): they open the page in their own table, with the bar verdict."""
    out = ["# Results: the paper's Tables I and II on our worlds and a real IFC building", '',
           'Generated by `python -m mesh_mcl_ros.evaluation.results_page` from the '
           '`results.json` of each evaluation (commands below). Paper rows are copied from its '
           'Tables I and II for the matching real dataset; ours are simulated (see '
           '"What these numbers do and do not show" at the end). C / R: Continuous / Reinit. '
           'Runs evaluated before map mode hedged the storey (`filter.map_inject_storeys`), '
           'tested it (`filter.map_storey_test_beams`, since 2026-12-21) or ScanContext++ '
           'used its own heading (`eval.scancontext_heading`, since 2026-12-21) are '
           'regenerated with those off: their commands set `filter.map_inject_storeys=0`, '
           '`filter.map_storey_test_beams=0` or `eval.scancontext_heading=false`.',
           '',
           REPRODUCIBILITY,
           '']
    loaded = {n: json.loads((Path(d) / 'results.json').read_text()) for n, d in runs.items()}
    for n, dirs in (extras or {}).items():
        for d in dirs:
            extra = json.loads((Path(d) / 'results.json').read_text())
            loaded[n] = merge_results(loaded[n], extra)
    if current:
        out += ['## Where it stands', '',
                'One row per world and as-built variant: the latest evaluation of its '
                'latest model (MCL Continuous Recall@1 m of the confidence decoder; a row '
                'name without a date ran with the defaults of its day, which its section '
                "names; the bar is issue 13's, set for the light as-built, and judged on the "
                'unrounded figure). Every run, older ones included, is in the next table; '
                'each has its own section below.', '']
        out += summary({n: loaded[n] for n in current}, verdict=True)
        out.append('')
    out += ['## Summary: MCL Continuous Recall@1 m of the confidence decoder, every run', '',
            'The last column is the localizer without any model (`mesh-mcl evaluate '
            '--locate`: every (re-)initialisation seeded by the single-scan search, the map '
            'likelihood alone after it) on the same queries, where it was run.', '']
    out += summary(loaded)
    out.append('')
    if trains:
        out += ['## Training time per model (2 CPU cores)', '',
                'Minutes of training steps and validations (the sum of `train_log.csv`); '
                'simulating the scan cache adds 2-4 min.', '', '| model | minutes |',
                '|---|---:|']
        out += [f'| {k} | {training_minutes(v):.0f} |' for k, v in trains.items()]
        out.append('')
        if curves:
            out += ['Validation during training (scans of the map, the heading searched; '
                    'for the diffusion head the MAP sample) against the minutes above:', '',
                    f'![learning curves]({curves})', '']
    for name, results in loaded.items():
        meta = results['meta']
        world = meta.get('world') or name
        out += [f'## {name}' + (f' (paper: {PAPER_DATASET[world]})'
                                if world in PAPER_DATASET else ''), '',
                f'{meta["num_trajectories"]} walks, {_total(meta["steps_per_trajectory"])} '
                'steps at '
                f'{meta["rate_hz"]} Hz in the as-built variant `{meta["as_built"]}`, seed '
                f'{meta["seed"]}, {meta["elapsed_s"] / 60:.1f} min'
                + (f' in {len(meta["commands"])} calls on the same queries (rows shared by '
                   'the calls checked identical, errors to 1e-9 relative)'
                   if 'commands' in meta else '')
                + '. Regenerate:', '',
                '```bash', *regenerate_commands(meta), '```', '',
                '### Table I: place recognition', '']
        out += table1(name, results, world)
        out += ['', '### Table II: Monte Carlo localization', '']
        out += table2(name, results, world)
        rec = results.get('recovery', {})
        if rec:
            out += ['', 'Recovery from mode collapse (recovered fraction, with / without '
                    "injection; map rows score the filter's estimate): " + ', '.join(
                        f'{_row_name(m, False)} '
                        f'{v["with_injection"]["recovered_fraction"]:.2f}'
                        f' / {v["without_injection"]["recovered_fraction"]:.2f}'
                        for m, v in ((m, rec[m]) for m in _ordered(rec)))]
        if meta.get('search'):
            out += [''] + search_lines(meta['search'])[:1]
        if name in links:
            out += ['', links[name]]
        out.append('')
    out += ['## What these numbers do and do not show', '', LIMITATIONS]
    if command:
        out += ['', '## How this page was made', '', '```bash', command, '```']
    return '\n'.join(out) + '\n'


#: Added to the commands of evaluations older than a map-mode default (their meta lacks the
#: key): the code now does it by default, so this is what reproduces them -- the storey
#: hedge (``filter.storeys``), the storey test (``filter.storey_test``) and ScanContext's own
#: heading (``eval.scancontext_heading``, since 2026-12-21).
NO_HEDGE = 'filter.map_inject_storeys=0'
NO_STOREY_TEST = 'filter.map_storey_test_beams=0'
NO_SC_HEADING = 'eval.scancontext_heading=false'
OLDER_DEFAULTS = (('map_inject_storeys', NO_HEDGE), ('map_storey_test_beams', NO_STOREY_TEST),
                  ('scancontext_heading', NO_SC_HEADING))


def regenerate_commands(meta: dict) -> list[str]:
    """The commands that reproduce a run's rows with today's code, each call's from what
    that call recorded (``call_keys`` of a merged run)."""
    commands = list(meta['commands'] if 'commands' in meta else [meta['command']])
    keys = meta.get('call_keys') or [list(meta)] * len(commands)
    out = []
    for c, recorded in zip(commands, keys):
        off = ' '.join(o for key, o in OLDER_DEFAULTS if key not in recorded)
        out.append(c if not off else c.replace(' --set ', f' --set {off} ', 1)
                   if ' --set ' in c else f'{c} --set {off}')
    return out


def _row_name(method: str, registration: bool = True) -> str:
    """The page's name of a results key (``METHOD`` or ``METHOD+map``; the recovery
    experiment's map rows score the filter's estimate, without the registration)."""
    suffix = ' + map likelihood' + (' + registration' if registration else '')
    return METHOD_NAMES[method.split('+')[0]] + (suffix if method.endswith('+map') else '')


def _ordered(rows: dict) -> list[str]:
    """The row names of ``rows`` in the paper's method order, map-mode rows (``+map``) last
    (whatever order the rows were written in, e.g. call by call when joined with ``--add``)."""
    return ([m for m in METHOD_ORDER if m in rows]
            + [f'{m}+map' for m in METHOD_ORDER if f'{m}+map' in rows])


def _total(steps) -> int:
    return int(sum(steps)) if isinstance(steps, (list, tuple)) else int(steps)


#: The closing section of the page.
LIMITATIONS = '''\
- Our worlds are procedural stand-ins sized like the paper's datasets (volume within a few
  per cent), not the datasets: exact CAD-like boxes instead of laser-scanned meshes, no glass,
  no furniture from the real sites. The FZK-Haus is a real architect's IFC model, but the
  scans are still simulated in it.
- The query scans are simulated too, with a deliberate gap to training (more range and
  direction noise, more dropout, another azimuth resolution, a raised sensor) and an as-built
  variant of the building (clutter, removed and added partitions, closed doors). A real
  Hesai/Ouster in a real building differs in ways this does not model (intensity, multipath,
  glass, moving people, motion blur beyond the simulated de-skew).
- Odometry is the paper's: ground-truth increments plus Gaussian noise.
- Training is the CPU recipe (one to four hours on 2 cores, heading-canonical network, cached
  scans), not the paper's 10-30 GPU-hours; the paper's rows come from its recipe on real data.
- One seed (1) is reported; the filter's map-mode settings were chosen on seed 2. Five walks
  are a small sample where the building is ambiguous: the stairwell's map-mode Continuous
  Recall@1 m is 0.76 on seed 1 and 0.58 on seed 2 (row "stairwell"), so differences of a few
  hundredths between rows mean little.'''


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--run', action='append', default=[], metavar='NAME=DIR',
                   help='an evaluation output folder (holds results.json)')
    p.add_argument('--add', action='append', default=[], metavar='NAME=DIR',
                   help="another evaluation of the run NAME's queries (more methods): its rows "
                        "join NAME's tables; refused unless both scored the same queries")
    p.add_argument('--train', action='append', default=[], metavar='NAME=CSV',
                   help='a training log (train_log.csv) for the minutes table')
    p.add_argument('--link', action='append', default=[], metavar='NAME=MARKDOWN',
                   help='extra Markdown (pictures) under a run')
    p.add_argument('--curves', metavar='PNG',
                   help='also draw the learning curves of the --train runs into this PNG and '
                        'show it on the page')
    p.add_argument('--current', action='append', default=[], metavar='NAME',
                   help="a --run that says where the project stands (its latest model's "
                        'latest evaluation); the current runs open the page in their own table')
    p.add_argument('--out', required=True, help='the Markdown file to write')
    args = p.parse_args(argv)

    def pairs(items):
        out = {}
        for item in items:
            if '=' not in item:
                p.error(f'expected NAME=VALUE, got {item!r}')
            k, v = item.split('=', 1)
            out[k] = v
        return out

    runs = {k: Path(v) for k, v in pairs(args.run).items()}
    extras: dict[str, list[Path]] = {}
    for item in args.add:
        k, _, v = item.partition('=')
        if not v:
            p.error(f'expected NAME=DIR, got {item!r}')
        if k not in runs:
            p.error(f'--add {item}: no --run named {k!r}')
        extras.setdefault(k, []).append(Path(v))
    for name in args.current:
        if name not in runs:
            p.error(f'--current {name}: no --run named {name!r}')
    missing = [str(d) for d in [*runs.values(), *(d for ds in extras.values() for d in ds)]
               if not (d / 'results.json').is_file()]
    if missing:
        print(f'no results.json in {", ".join(missing)}', file=sys.stderr)
        return 1
    command = 'python -m mesh_mcl_ros.evaluation.results_page ' + ' '.join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    trains = {k: Path(v) for k, v in pairs(args.train).items()}
    curves = ''
    if args.curves:
        if not trains:
            p.error('--curves draws the --train logs: give at least one --train')
        from mesh_mcl_ros.plots.training_curves import plot_runs
        plot_runs(trains, args.curves, legend_columns=CURVES_LEGEND_COLUMNS)
        curves = os.path.relpath(Path(args.curves).resolve(), Path(args.out).resolve().parent)
    try:
        text = page(runs, trains, pairs(args.link), command, curves, extras,
                    args.current)
    except MergeError as e:
        print(f'cannot merge: {e}', file=sys.stderr)
        return 1
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
