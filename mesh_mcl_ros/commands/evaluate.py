"""``mesh-mcl evaluate``: the paper's Tables I and II (and the recovery experiment) on a world
or a mesh.

    mesh-mcl evaluate --world NAME|--mesh FILE [--model FILE] [--model-conf FILE]
                      [--diffusion FILE] [--locate] [--as-built LEVEL] [--out DIR] [--quick]
                      [--json]
                      [--seed S] [--steps N] [--trajectories N] [--set SECTION.KEY=VALUE ...]

Every model file is assigned to the method its metadata names (``head`` diffusion ->
``diffusion``; decoder with ``confidence`` -> ``decoder_conf``, without -> ``decoder``);
``--model-conf`` / ``--diffusion`` must hold that kind of model. ``random`` and ``scancontext``
are built from the map. A method without a file is left out of the results and listed in
``meta.missing`` with the reason; without any model file only the baselines run (what
ScanContext++ and random do in a building before a model is trained). ``--locate`` adds the
model-free localizer (beyond the paper): every (re-)initialisation seeded by the whole-floor
search of that scan (``mesh_mcl_ros.locate``), weighed by the map likelihood alone; map-mode
MCL and recovery rows only, seconds to half a minute per search. With ``--json``
stdout carries only the results object; logs and progress bars go to stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from pathlib import Path

import numpy as np

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError

log = logging.getLogger(__name__)

#: Seed sub-streams of the command (``numpy.random.default_rng([seed, TAG])``).
SEQUENCE_STREAM = 10
BASELINE_STREAM = 11
#: Exit status after Ctrl-C once the finished methods' rows are written (128 + SIGINT).
INTERRUPTED_EXIT = 130
#: Why a model-backed method is absent when no file provides it.
MISSING_REASONS = {
    'diffusion': 'no diffusion model given (pass --diffusion FILE)',
    'decoder': 'no plain decoder model given (pass --model FILE of a decoder trained with '
               'model.confidence=false)',
    'decoder_conf': 'no confidence decoder given (pass --model-conf FILE, or --model FILE of '
                    'a decoder trained with model.confidence=true)',
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('evaluate', help='place recognition + MCL tables (paper Tables I, II)',
                       description='Place recognition (paper Table I), MCL Continuous and '
                                   'Reinit (Table II) and the recovery experiment on a world '
                                   'or a mesh.')
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument('--world', metavar='NAME', help='benchmark world (mesh-mcl world list)')
    where.add_argument('--mesh', metavar='FILE', help='building mesh / IFC file')
    p.add_argument('--model', metavar='FILE',
                   help='exported model (its metadata says which method it is); without any '
                        'model file only the baselines (random, scancontext) run')
    p.add_argument('--model-conf', metavar='FILE', help='exported confidence decoder')
    p.add_argument('--diffusion', metavar='FILE', help='exported diffusion model')
    p.add_argument('--locate', action='store_true',
                   help='also evaluate the localizer without a model: the filter seeded by '
                        'the single-scan search (mesh-mcl locate) of every (re-)initialising '
                        'scan, weighed by the map likelihood alone (map-mode rows only; one '
                        'search per Reinit segment: minutes to an hour)')
    p.add_argument('--as-built', metavar='LEVEL',
                   help='as-built variant of the query scans: none, light, heavy '
                        '(default eval.as_built_level)')
    p.add_argument('--out', metavar='DIR', help='write results.json, tables.md, PNGs here')
    p.add_argument('--quick', action='store_true',
                   help='short run (minutes): few short trajectories, small ScanContext '
                        'database, few recovery trials')
    p.add_argument('--json', action='store_true', help='print the results JSON on stdout')
    p.add_argument('--seed', type=int, help='evaluation seed (default eval.seed)')
    p.add_argument('--steps', type=int, help='steps per trajectory (eval.steps_per_trajectory)')
    p.add_argument('--trajectories', type=int, help='query trajectories (eval.num_trajectories)')
    p.add_argument('--no-plots', action='store_true', help='skip the PNGs')
    p.add_argument('--config', metavar='FILE', help='YAML config on top of the defaults')
    p.add_argument('--set', nargs='*', default=[], metavar='SECTION.KEY=VALUE',
                   help='config overrides, applied last')
    p.set_defaults(func=run)


def resolve_config(args: argparse.Namespace) -> Config:
    """Defaults <- --config <- --quick <- --steps / --trajectories / --seed / --as-built <-
    --set."""
    from mesh_mcl_ros.evaluate import quick_config

    cfg = Config.load(args.config) if args.config else Config()
    if args.quick:
        quick_config(cfg)
    for name, value in (('eval.steps_per_trajectory', args.steps),
                        ('eval.num_trajectories', args.trajectories), ('eval.seed', args.seed),
                        ('eval.as_built_level', args.as_built)):
        if value is not None:
            cfg.set(name, value)
    cfg = cfg.override(args.set)
    from mesh_mcl_ros.worlds import LEVELS

    if cfg.eval.as_built_level not in LEVELS:   # before minutes of models and databases
        raise ConfigError(f'eval.as_built_level (--as-built) must be one of '
                          f'{", ".join(LEVELS)}, got {cfg.eval.as_built_level!r}')
    return cfg


def model_kind(path: str | Path) -> str:
    """The method an exported model file stands for, from its metadata."""
    from mesh_mcl_ros.model.export import load_exported

    _, meta = load_exported(path)
    if meta.get('head') == 'diffusion':
        return 'diffusion'
    return 'decoder_conf' if meta.get('confidence') else 'decoder'


def assign_models(model: str | None, model_conf: str | None, diffusion: str | None
                  ) -> dict[str, str]:
    """``{method: file}`` for the given files (see the module docstring).

    Raises:
        ConfigError: a file holds another kind of model than its flag says, or two files
        claim the same method.
    """
    out: dict[str, str] = {}
    for flag, path, expected in (('--model', model, None), ('--model-conf', model_conf,
                                                            'decoder_conf'),
                                 ('--diffusion', diffusion, 'diffusion')):
        if path is None:
            continue
        kind = model_kind(path)
        if expected is not None and kind != expected:
            raise ConfigError(f'{flag} {path} holds a "{kind}" model, not "{expected}"; pass it '
                              'as --model (its metadata decides) or give the right file')
        if kind in out:
            raise ConfigError(f'{out[kind]} and {path} are both "{kind}" models; give one file '
                              'per method')
        out[kind] = str(path)
    return out


def build_sources(files: dict[str, str], map_building, cfg: Config, seed: int,
                  progress: bool) -> tuple[dict, dict[str, str]]:
    """Sources ``{method: ObservationSource}`` (baselines.factory) and ``{method: reason}``
    of the model-backed methods left out."""
    from mesh_mcl_ros.baselines import make_source

    rng = np.random.default_rng([seed, BASELINE_STREAM])
    sources = {name: make_source(name, cfg, map_building, model_path=path)
               for name, path in files.items()}
    for name in ('random', 'scancontext'):
        sources[name] = make_source(name, cfg, map_building, rng=rng, progress=progress)
    missing = {m: why for m, why in MISSING_REASONS.items() if m not in sources}
    return sources, missing


def run(args: argparse.Namespace) -> int:
    from mesh_mcl_ros.evaluate import evaluate
    from mesh_mcl_ros.evaluation import make_query_sequences
    from mesh_mcl_ros.evaluation.report import (tables_markdown, write_outputs, write_plots,
                                                write_walks)
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import as_built, build_world, load_building_mesh

    cfg = resolve_config(args)
    seed = cfg.eval.seed
    progress = True
    dataset = args.world or Path(args.mesh).stem
    files = assign_models(args.model, args.model_conf, args.diffusion)
    if args.locate and not cfg.filter.map_likelihood:  # before any simulation
        raise ConfigError('--locate weighs by the map likelihood alone; it needs '
                          'filter.map_likelihood=true')
    if files:
        log.info('models: %s', files)
    else:
        log.warning('no model file given (--model): only the baselines random and '
                    'scancontext are evaluated')

    map_mesh = build_world(args.world) if args.world else load_building_mesh(args.mesh, cfg.mesh)
    map_building = Building.from_mesh(map_mesh, cfg)
    # models first: a file made for another mesh is refused before any simulation
    sources, missing = build_sources(files, map_building, cfg, seed, progress)
    level = cfg.eval.as_built_level
    query_building = Building.from_mesh(as_built(map_mesh, level, seed, cfg.floors), cfg)
    sequences = make_query_sequences(query_building, cfg,
                                     np.random.default_rng([seed, SEQUENCE_STREAM]),
                                     progress=progress)
    for name, why in missing.items():
        log.warning('%s not evaluated: %s', name, why)
    command = command_line(args)
    meta = {'dataset': dataset, 'world': args.world, 'mesh': args.mesh, 'as_built': level,
            'quick': bool(args.quick), 'models': files, 'command': command,
            'mesh_fingerprint': map_building.mesh_map.fingerprint,
            'query_sensor': _query_sensor_meta(cfg), 'provenance': provenance(files)}
    search = None
    if args.locate:
        from mesh_mcl_ros.evaluation.methods import search_method

        search = search_method(map_building.mesh_map, cfg)
    result = evaluate(map_building, sequences, sources, cfg, seed, missing, meta, progress,
                      search=search)
    results = result.to_json()
    if args.out:
        # the numbers first: a figure that fails must not lose an hour of evaluation
        write_outputs(args.out, results, cfg, command, dataset, [])
        walks = write_walks(args.out, result)       # every step, for a look at the misses
        pngs = []
        if not args.no_plots:
            try:
                pngs = write_plots(args.out, result, map_building, cfg)
            except Exception as exc:   # matplotlib, a snapshot: the tables are written
                log.error('the figures failed (%s: %s); results.json and tables.md are '
                          'written', type(exc).__name__, exc)
        written = write_outputs(args.out, results, cfg, command, dataset, [walks, *pngs])
        log.info('wrote %s, %s and %d PNGs', ', '.join(str(p) for p in written), walks,
                 len(pngs))
    if args.json:
        json.dump(results, sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        sys.stdout.write(tables_markdown(results, dataset))
    if 'interrupted' in results['meta']:
        log.warning('interrupted (Ctrl-C) during %s: the rows of the methods finished before '
                    'it are written; meta.missing names the rest', results['meta']['interrupted'])
        return INTERRUPTED_EXIT
    return 0


def command_line(args: argparse.Namespace) -> str:
    """The command line that reproduces this run, rebuilt from the parsed arguments."""
    parts = ['mesh-mcl', 'evaluate']
    for flag in ('world', 'mesh', 'model', 'model_conf', 'diffusion', 'as_built', 'out',
                 'seed', 'steps', 'trajectories', 'config'):
        value = getattr(args, flag)
        if value is not None:
            parts += [f'--{flag.replace("_", "-")}', str(value)]
    for flag in ('locate', 'quick', 'json', 'no_plots'):
        if getattr(args, flag):
            parts.append(f'--{flag.replace("_", "-")}')
    if args.set:
        parts += ['--set', *args.set]
    return ' '.join(shlex.quote(p) for p in parts)


def provenance(files: dict[str, str]) -> dict:
    """What else a row depends on, for ``meta.provenance``: the git commit of the code (and
    whether the tree had changes; None outside a checkout), the sha256 of each model file,
    what ``model.inference_precision: auto`` (the default) resolves to on this CPU (bf16 and
    fp32 give different numbers), and the torch and Open3D versions."""
    import hashlib
    import subprocess

    import open3d
    import torch

    from mesh_mcl_ros.model.precision import resolve_precision

    root = Path(__file__).resolve().parents[2]

    def git(*argv: str) -> str | None:
        try:
            done = subprocess.run(['git', '-C', str(root), *argv], capture_output=True,
                                  text=True, timeout=10, check=True)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip()

    commit = git('rev-parse', 'HEAD')
    status = git('status', '--porcelain', '--untracked-files=no') if commit else None
    sha = {}
    for name, path in files.items():
        digest = hashlib.sha256()
        with open(path, 'rb') as fh:
            for block in iter(lambda: fh.read(1 << 20), b''):
                digest.update(block)
        sha[name] = digest.hexdigest()
    return {'git_commit': commit, 'git_dirty': None if status is None else bool(status),
            'model_sha256': sha,
            'auto_precision': resolve_precision('auto', torch.device('cpu')),
            'torch': torch.__version__, 'open3d': open3d.__version__}


def _query_sensor_meta(cfg: Config) -> dict:
    """The query sensor (sim-to-real gap) for ``meta``."""
    from dataclasses import asdict

    from mesh_mcl_ros.evaluation import query_sensor

    sensor, noise = query_sensor(cfg)
    return {'pattern': sensor.pattern, 'azimuth_steps': sensor.sim_azimuth_steps,
            'height_offset_m': cfg.eval.query_height_offset_m, 'noise': asdict(noise)}
