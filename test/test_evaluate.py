"""The evaluation harness on a tiny two-storey building with exact synthetic sources.

An oracle source (a MoG centred on the true sensor position of each query scan) must score
recall@1 ~ 1 and a random source must score low: the harness has to tell a perfect method
from a useless one. Also checked: Reinit scoring steps, the DESIGN.md JSON keys, tables.md,
the PNGs, and recovery with / without hypothesis injection.
"""

from __future__ import annotations

import json

import numpy as np
from PIL import Image
import pytest
import trimesh

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.evaluate import evaluate
from mesh_mcl_ros.evaluation import make_query_sequences
from mesh_mcl_ros.evaluation.recovery import wrong_position
from mesh_mcl_ros.evaluation.mcl_runs import ModeRun
from mesh_mcl_ros.evaluation.report import walk_errors, write_outputs, write_plots
from mesh_mcl_ros.evaluation.sequences import storey_of
from mesh_mcl_ros.mesh import Building
from mesh_mcl_ros.model import MoG
from mesh_mcl_ros.plots.eval_plots import curve_styles, plot_recall_curves

METRIC_KEYS = ['recall@4', 'recall@2', 'recall@1', 'recall@0.5', 'recall@0.25', 'recall@0.1',
               'mean_error_m']
YAW_KEYS = ['median_yaw_error_deg', 'p90_yaw_error_deg']
LENGTH, WIDTH, STOREY = 10.0, 6.0, 3.2
STEPS = 25


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    return box


def two_storey_mesh(slab: float = 0.2, wall: float = 0.2) -> trimesh.Trimesh:
    """Two identical 10 m x 6 m storeys (slabs at z = 0 and 3.2 m), a pillar through both."""
    top = 2 * STOREY
    parts = [_box([0, 0, k * STOREY - slab], [LENGTH, WIDTH, k * STOREY]) for k in range(3)]
    parts += [_box([0, 0, -slab], [wall, WIDTH, top]),
              _box([LENGTH - wall, 0, -slab], [LENGTH, WIDTH, top]),
              _box([0, 0, -slab], [LENGTH, wall, top]),
              _box([0, WIDTH - wall, -slab], [LENGTH, WIDTH, top]),
              _box([3.0, 2.0, -slab], [3.6, 2.6, top])]
    return trimesh.util.concatenate(parts)


def tiny_config() -> Config:
    return Config().override([
        'sensor.pattern=velodyne_vlp16', 'sensor.sim_azimuth_steps=180',
        'eval.query_azimuth_steps=120', 'preprocess.num_points=256',
        'filter.num_particles=300', 'filter.dbscan_min_samples=30',
        'eval.num_trajectories=2', f'eval.steps_per_trajectory={STEPS}',
        'eval.recovery_trials=3', 'eval.recovery_budget_steps=8', 'eval.plot_snapshots=3',
    ])


class OracleSource:
    """Exact observation model: a MoG centred on the true position of each known scan."""

    def __init__(self, sequences, sigma_m: float = 0.3) -> None:
        self.truth = {scan.tobytes(): pose[:3] for seq in sequences
                      for scan, pose in zip(seq.scans, seq.truth)}
        self.sigma_m = sigma_m

    def predict(self, points: np.ndarray) -> MoG:
        mean = self.truth[np.asarray(points).tobytes()]
        return MoG(mean[None], [[self.sigma_m, self.sigma_m]], [1.0], beta=0.9)


class UselessSource:
    """Ignores the scan: five uniform random poses of the building."""

    def __init__(self, building: Building, rng: np.random.Generator) -> None:
        self.building, self.rng = building, rng

    def predict(self, points: np.ndarray) -> MoG:
        return MoG.from_hypotheses(self.building.sampler.sample(5, self.rng)[:, :3], 0.5)


@pytest.fixture(scope='module')
def setup():
    cfg = tiny_config()
    building = Building.from_mesh(two_storey_mesh(), cfg)
    sequences = make_query_sequences(building, cfg, np.random.default_rng(7), progress=False)
    sources = {'decoder_conf': OracleSource(sequences),
               'random': UselessSource(building, np.random.default_rng(3))}
    result = evaluate(building, sequences, sources, cfg, seed=5,
                      missing={'diffusion': 'no file'}, progress=False)
    return cfg, building, sequences, result


def test_sequences_follow_the_config(setup):
    cfg, building, sequences, _ = setup
    assert len(sequences) == 2
    for seq in sequences:
        assert seq.truth.shape == (STEPS, 7) and seq.scans.shape == (STEPS, 256, 3)
        assert np.allclose(np.diff(seq.stamps), 1.0 / cfg.eval.rate_hz)
        assert np.allclose(seq.deltas[0], [0, 0, 0, 0, 0, 0, 1])
        # sensor at the planned height (+ the query mounting offset) above a slab
        height = cfg.poses.height_mean_m + cfg.eval.query_height_offset_m
        ground = seq.truth[:, 2] - height
        assert np.min(np.abs(ground[:, None] - [0.0, STOREY]), axis=1).max() < 0.05
        # noisy odometry: close to, but not exactly, the true increments
        step = np.linalg.norm(np.diff(seq.truth[:, :3], axis=0), axis=1)
        odom = np.linalg.norm(seq.deltas[1:, :3], axis=1)
        assert np.abs(odom - step).max() < 1.0
        assert np.abs(odom - step).max() > 1e-4


def test_harness_separates_perfect_from_useless(setup):
    _, _, _, result = setup
    out = result.to_json()
    pr, cont = out['place_recognition'], out['mcl']['continuous']
    assert pr['decoder_conf']['recall@1'] == pytest.approx(1.0)
    assert pr['decoder_conf']['mean_error_m'] == pytest.approx(0.0, abs=1e-9)
    assert cont['decoder_conf']['recall@1'] >= 0.9
    assert out['mcl']['reinit']['decoder_conf']['recall@1'] >= 0.9
    assert pr['random']['recall@1'] < 0.3
    assert cont['random']['recall@1'] < 0.3
    assert pr['random']['mean_error_m'] > 2.0
    assert result.betas['decoder_conf'] == pytest.approx(np.full(2 * STEPS, 0.9))


def test_reinit_scored_exactly_every_tenth_step(setup):
    _, _, sequences, result = setup
    for method in result.methods:
        for steps, errors in zip(result.reinit[method].steps, result.reinit[method].errors):
            assert steps.tolist() == [10, 20]
            assert len(errors) == 2
        assert [s.tolist() for s in result.continuous[method].steps] == \
            [list(range(1, STEPS + 1))] * len(sequences)
    assert result.meta['reinit_scored_steps'] == [10, 20]


def test_reinit_reinitialises_at_segment_starts(setup, monkeypatch):
    import mesh_mcl_ros.filter as filt

    cfg, building, sequences, _ = setup
    calls = []
    original = filt.ParticleFilter.initialize

    def counting(self):
        calls.append(1)
        original(self)

    monkeypatch.setattr(filt.ParticleFilter, 'initialize', counting)
    from mesh_mcl_ros.evaluation.mcl_runs import run_mode
    from mesh_mcl_ros.evaluation.methods import make_methods, predict_all

    method = make_methods({'decoder_conf': OracleSource(sequences)})[0]
    preds = predict_all(method, sequences, progress=False)
    run_mode(method, preds, sequences[:1], cfg, building.sampler.sample, 0, 10,
             progress=False)
    assert len(calls) == 3          # steps 1, 11 and 21 of one 25-step sequence
    calls.clear()
    run_mode(method, preds, sequences[:1], cfg, building.sampler.sample, 0, None,
             progress=False)
    assert len(calls) == 1


def test_json_has_exactly_the_design_keys(setup):
    _, _, _, result = setup
    out = json.loads(json.dumps(result.to_json()))       # plain JSON types only
    assert set(out) == {'place_recognition', 'mcl', 'recovery', 'meta'}
    assert set(out['mcl']) == {'continuous', 'reinit'}
    assert set(out['place_recognition']) == {'decoder_conf', 'random'}
    for table in (out['place_recognition'], out['mcl']['continuous'], out['mcl']['reinit']):
        # MCL: the paper's filter and the map-mode rows (filter.map_likelihood, on by default)
        assert set(table) <= {'decoder_conf', 'random', 'decoder_conf+map', 'random+map'}
        for row in table.values():
            # two storeys: every row also tells how often the estimate is on the right one
            assert list(row) == METRIC_KEYS + (YAW_KEYS if table is not out['place_recognition']
                                               else []) + ['right_storey']
    assert set(out['mcl']['continuous']) == {'decoder_conf', 'random', 'decoder_conf+map',
                                             'random+map'}
    assert set(out['recovery']) == set(out['mcl']['continuous'])
    assert 'diffusion' not in out['place_recognition']
    assert out['meta']['missing'] == {'diffusion': 'no file'}
    for runs in out['recovery'].values():
        assert set(runs) == {'with_injection', 'without_injection'}


def test_right_storey_tells_the_oracle_from_random(setup):
    _, _, _, result = setup
    out = result.to_json()
    for table in (out['place_recognition'], out['mcl']['continuous']):
        assert table['decoder_conf']['right_storey'] == pytest.approx(1.0)
    # a uniform guess over two equal storeys is right about half the time
    assert 0.2 < out['place_recognition']['random']['right_storey'] < 0.8
    est, truth = result.continuous['decoder_conf'].all_positions()
    assert est.shape == truth.shape == (result.queries.shape[0], 3)
    np.testing.assert_allclose(truth, result.queries)


def test_recovery_needs_injection(setup):
    _, _, _, result = setup
    rec = result.to_json()['recovery']['decoder_conf']
    assert rec['with_injection']['recovered_fraction'] == pytest.approx(1.0)
    # injected at the end of step 1, weighed and resampled onto the truth at step 2
    assert rec['with_injection']['mean_steps'] == pytest.approx(2.0)
    assert rec['without_injection']['recovered_fraction'] == pytest.approx(0.0)
    assert rec['without_injection']['mean_steps'] is None


def test_wrong_position_is_another_storey_or_far():
    floor = np.array([[x, y, z] for z in (0.0, 3.2) for x in range(10) for y in range(5)],
                     float)
    truth = np.array([2.0, 2.0, 0.7])
    assert wrong_position(truth, floor, 2.0, 0.7) == pytest.approx([2.0, 2.0, 3.9])
    single = floor[floor[:, 2] == 0.0]
    assert wrong_position(np.array([2.0, 1.0, 0.7]), single, 2.0, 0.7) == \
        pytest.approx([9.0, 4.0, 0.7])


def test_outputs_tables_and_pngs(setup, tmp_path):
    cfg, building, _, result = setup
    pngs = write_plots(tmp_path, result, building, cfg)
    out = result.to_json()
    write_outputs(tmp_path, out, cfg, 'mesh-mcl evaluate --world tiny', 'tiny', pngs)
    assert json.loads((tmp_path / 'results.json').read_text()) == json.loads(json.dumps(out))
    assert Config.load(tmp_path / 'config.yaml') == cfg
    assert 'mesh-mcl evaluate --world tiny' in (tmp_path / 'README.md').read_text()
    tables = (tmp_path / 'tables.md').read_text()
    rows = {label: [line for line in tables.splitlines() if f'| {label} |' in line]
            for label in ('Random', 'Transformer Decoder w/ Confidence Pred.')}
    assert all(len(r) == 3 for r in rows.values())      # Table I, Table II, recovery
    assert 'Diffusion' not in tables.split('## Not evaluated')[0]
    assert '- diffusion: no file' in tables
    assert any(name.startswith('beta_error_decoder_conf') for name in pngs)
    visited = set(storey_of(result.queries, [0.0, STOREY], cfg.poses.height_mean_m).tolist())
    assert {f'particles_storey{j}.png' for j in visited} <= set(pngs)
    assert 'recall_curves.png' in pngs and 'walk_errors.png' in pngs
    for name in pngs:
        img = np.asarray(Image.open(tmp_path / name).convert('RGB')).astype(np.int64)
        assert img.shape[0] > 200 and img.shape[1] > 200
        colours = np.unique((img[..., 0] << 16) | (img[..., 1] << 8) | img[..., 2])
        assert len(colours) > 20                                   # not a blank canvas


def test_walks_file_holds_every_scored_step(setup, tmp_path):
    """``walks.csv.gz``: one row per scored step of every method and mode, the same errors
    as the tables (Recall@1 m recomputed from the file equals results.json's), truth and
    estimate positions that give that error, storeys as the right-storey column counts."""
    import csv
    import gzip

    from mesh_mcl_ros.evaluation.report import WALKS_COLUMNS, WALKS_FILE, write_walks

    cfg, _, sequences, result = setup
    assert write_walks(tmp_path, result) == WALKS_FILE
    with gzip.open(tmp_path / WALKS_FILE, 'rt', newline='') as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == WALKS_COLUMNS
    out = result.to_json()
    total = sum(len(s) for s in sequences)
    for mode, table in (('place', out['place_recognition']),
                        ('continuous', out['mcl']['continuous']),
                        ('reinit', out['mcl']['reinit'])):
        for method, metrics in table.items():
            mine = [r for r in rows if r['mode'] == mode and r['method'] == method]
            run = None if mode == 'place' else \
                (result.continuous if mode == 'continuous' else result.reinit)[method]
            assert len(mine) == (total if run is None else len(run.all_errors()))
            err = np.array([float(r['error_m']) for r in mine])
            assert np.mean(err <= 1.0) == pytest.approx(metrics['recall@1'], abs=1e-9)
            truth = np.array([[float(r[f'truth_{a}']) for a in 'xyz'] for r in mine])
            est = np.array([[float(r[f'est_{a}']) for a in 'xyz'] for r in mine])
            np.testing.assert_allclose(np.linalg.norm(est - truth, axis=1), err, atol=2e-4)
            right = np.mean([r['truth_storey'] == r['est_storey'] for r in mine])
            assert right == pytest.approx(metrics['right_storey'], abs=1e-9)
            if mode == 'place':
                assert [int(r['step']) for r in mine[:len(sequences[0])]] == \
                    list(range(1, len(sequences[0]) + 1))
                np.testing.assert_allclose([float(r['beta']) for r in mine],
                                           result.betas[method], atol=1e-4)
            else:
                assert all(r['yaw_error_deg'] != '' for r in mine)
    assert {r['walk'] for r in rows} == {str(i) for i in range(len(sequences))}


def test_misses_add_up_to_the_tables_and_tell_a_storey_from_a_place(setup, tmp_path, capsys):
    """``mesh-mcl misses``: per method the recall of results.json, as many missed steps as
    the runs of misses hold, each run within one walk; a cloud one storey up at the right
    x, y is a ``storey`` miss, one across the floor plan a ``place`` miss."""
    from mesh_mcl_ros.cli import main
    from mesh_mcl_ros.evaluation.misses import misses, PLACE, read_walks, STOREY
    from mesh_mcl_ros.evaluation.report import WALKS_COLUMNS, write_walks

    _, _, _, result = setup
    write_walks(tmp_path, result)
    rows = read_walks(tmp_path)
    out = result.to_json()
    for mode, table in (('continuous', out['mcl']['continuous']),
                        ('place', out['place_recognition'])):
        found = misses(rows, mode)
        assert [m.method for m in found] == list(table)
        for m in found:
            assert m.recall == pytest.approx(table[m.method]['recall@1'], abs=1e-9)
            assert sum(x.steps for x in m.misses) == round((1 - m.recall) * m.scored)
            assert all(x.last_step - x.first_step + 1 >= x.steps for x in m.misses)
    # made-up rows: truth on storey 0; three steps one storey up at the right x, y, then
    # two steps 5 m off on the right storey (one run, mostly a storey miss), then a hit

    def row(step, ex, ez, es):
        values = dict(zip(WALKS_COLUMNS, ['continuous', 'm', '0', str(step), '1', '1', '0.7',
                                          str(ex), '1', str(ez), '', '', '', '0', es]))
        values['error_m'] = str(np.hypot(ex - 1, ez - 0.7))
        return values
    made = [row(1, 1.0, 3.7, '1'), row(2, 1.0, 3.7, '1'), row(3, 1.2, 3.7, '1'),
            row(4, 6.0, 0.7, '0'), row(5, 6.0, 0.7, '0'), row(6, 1.1, 0.7, '0')]
    (m,) = misses(made)
    assert [(x.first_step, x.last_step, x.kind) for x in m.misses] == [(1, 5, STOREY)]
    assert m.misses[0].wrong_storey == pytest.approx(0.6)           # mostly one floor off
    made[3], made[4] = row(4, 1.0, 0.7, '0'), row(5, 6.0, 0.7, '0')
    (m,) = misses(made)
    assert [(x.first_step, x.last_step, x.kind) for x in m.misses] == [(1, 3, STOREY),
                                                                       (5, 5, PLACE)]
    assert m.lost_to(STOREY) == 3 and m.lost_to(PLACE) == 1
    assert m.recall == pytest.approx(2 / 6)
    # the command
    assert main(['misses', str(tmp_path), '--method', 'decoder_conf', '--json']) == 0
    printed = json.loads(capsys.readouterr().out)
    assert set(printed) == {'decoder_conf'}
    assert printed['decoder_conf']['recall'] == pytest.approx(
        out['mcl']['continuous']['decoder_conf']['recall@1'])
    assert main(['misses', str(tmp_path), '--method', 'nope']) == 1
    assert 'no continuous rows for nope' in capsys.readouterr().err
    assert main(['misses', str(tmp_path / 'none')]) == 1


def test_too_short_sequences_refused(setup):
    cfg, building, sequences, _ = setup
    short = [s for s in sequences]
    cfg2 = Config.from_dict(cfg.to_dict())
    cfg2.set('eval.reinit_every', STEPS + 1)
    with pytest.raises(ConfigError, match='reinit_every'):
        evaluate(building, short, {'decoder_conf': OracleSource(sequences)}, cfg2,
                 progress=False)


def test_methods_in_paper_order_and_confidence_rule():
    from mesh_mcl_ros.evaluation.mcl_runs import filter_config
    from mesh_mcl_ros.evaluation.methods import make_methods

    names = ['decoder_conf', 'scancontext', 'decoder', 'random', 'diffusion']
    methods = make_methods({n: object() for n in names})
    assert [m.name for m in methods] == ['random', 'scancontext', 'diffusion', 'decoder',
                                         'decoder_conf']
    fcfg = Config().filter
    flags = {m.name: filter_config(m, fcfg).use_confidence for m in methods}
    assert flags == {'random': False, 'scancontext': False, 'diffusion': False,
                     'decoder': False, 'decoder_conf': True}
    assert filter_config(methods[0], fcfg, inject_k=0).inject_k == 0


@pytest.mark.parametrize('mode', ['noisy_gt', 'drift'])
def test_odometry_modes_track_the_truth(setup, mode):
    from mesh_mcl_ros import geometry

    cfg, building, _, _ = setup
    cfg2 = Config.from_dict(cfg.to_dict())
    cfg2.set('eval.odometry', mode)
    seq = make_query_sequences(building, cfg2, np.random.default_rng(11), num=1, steps=12,
                               progress=False)[0]
    pose = seq.truth[0]
    for t in range(1, len(seq)):
        pose = geometry.compose(pose, seq.deltas[t])
    travelled = np.linalg.norm(np.diff(seq.truth[:, :3], axis=0), axis=1).sum()
    drift = np.linalg.norm(pose[:3] - seq.truth[-1, :3])
    assert 0.0 < drift < 0.5 * max(travelled, 1.0)


def test_map_rows_are_registered_and_report_heading(setup):
    """The +map rows score converged estimates after scan-to-mesh registration: with the
    oracle MoG (0.3 m sigma) they reach Recall@0.1 m that the paper's filter cannot."""
    _, _, _, result = setup
    out = result.to_json()['mcl']['continuous']
    assert result.continuous['decoder_conf+map'].refined > 0
    assert result.continuous['decoder_conf'].refined == 0
    assert out['decoder_conf+map']['recall@0.1'] > out['decoder_conf']['recall@0.1'] + 0.2
    assert out['decoder_conf+map']['median_yaw_error_deg'] < 1.0
    for row in out.values():
        assert 0.0 <= row['median_yaw_error_deg'] <= row['p90_yaw_error_deg'] <= 180.0


def test_recall_curves_keep_one_colour_per_method_and_leave_the_curves_uncovered(tmp_path):
    # place recognition has fewer methods than the MCL panels: a method keeps its colour
    panels = {'place recognition': {'random': np.ones(3), 'decoder_conf': np.zeros(3)},
              'MCL': {'random': np.ones(3), 'scancontext': np.ones(3),
                      'decoder_conf': np.zeros(3)}}
    methods, colours, styles = curve_styles(panels)
    assert methods == ['random', 'decoder_conf', 'scancontext']
    assert len(set(colours.values())) == 3 and set(styles.values()) == {'-'}
    many = {'p': {f'm{i}': np.zeros(1) for i in range(12)}}
    _, c, st = curve_styles(many)
    assert c['m10'] == c['m0'] and st['m10'] == '--' and st['m0'] == '-'
    path = plot_recall_curves(tmp_path / 'r.png', panels)
    w, h = Image.open(path).size
    # the shared legend adds a strip under the panels
    assert h > 0.8 * w / 2 * 1.05


def test_walk_errors_mark_the_steps_on_a_wrong_storey():
    """The walk-error figure's data: per walk the scored steps, their errors and which
    estimates sit on another storey than the truth (the x, y may be right)."""
    from types import SimpleNamespace
    h = 0.7
    truth = np.array([[1.0, 1.0, h], [1.5, 1.0, h], [2.0, 1.0, STOREY + h]])
    est = np.array([[1.0, 1.2, STOREY + h], [1.5, 1.0, h], [2.0, 1.0, h]])
    err = np.linalg.norm(est - truth, axis=1)
    run = ModeRun(steps=[np.array([1, 2, 3])], errors=[err], estimates=[est], truths=[truth])
    bare = ModeRun(steps=[np.array([1])], errors=[np.array([0.0])])    # no estimates kept
    result = SimpleNamespace(snapshot_method='decoder_conf',
                             continuous={'decoder_conf': run, 'decoder_conf+map': bare,
                                         'random': run},
                             floor_heights=np.array([0.0, STOREY]), sensor_height_m=h)
    walks = walk_errors(result)
    assert list(walks) == ['decoder_conf']
    ((steps, errors, wrong),) = walks['decoder_conf']
    assert steps.tolist() == [1, 2, 3]
    assert errors == pytest.approx([np.hypot(0.2, STOREY), 0.0, STOREY])
    assert wrong.tolist() == [True, False, True]


class InterruptedSource:
    """Ctrl-C arrives after ``after`` predictions of this method."""

    def __init__(self, inner, after: int) -> None:
        self.inner, self.after, self.calls = inner, after, 0

    def predict(self, points: np.ndarray) -> MoG:
        self.calls += 1
        if self.calls > self.after:
            raise KeyboardInterrupt
        return self.inner.predict(points)


def test_ctrl_c_keeps_the_finished_methods_rows(setup, tmp_path):
    cfg, building, sequences, full = setup
    sources = {'decoder_conf': InterruptedSource(OracleSource(sequences), after=7),
               'random': UselessSource(building, np.random.default_rng(3)),
               'scancontext': UselessSource(building, np.random.default_rng(4))}
    result = evaluate(building, sequences, sources, cfg, seed=5,
                      missing={'diffusion': 'no file'}, progress=False)
    out, ref = result.to_json(), full.to_json()
    assert result.methods == ['random', 'scancontext']
    assert out['meta']['interrupted'] == 'decoder_conf'
    assert 'interrupted (Ctrl-C) while it ran' in out['meta']['missing']['decoder_conf']
    assert out['meta']['missing']['diffusion'] == 'no file'
    # what is kept is what the uninterrupted call gives, to the last digit; nothing partial
    assert out['place_recognition']['random'] == ref['place_recognition']['random']
    for k in ('random', 'random+map'):
        assert out['mcl']['continuous'][k] == ref['mcl']['continuous'][k]
    assert set(out['mcl']['continuous']) == {'random', 'random+map', 'scancontext',
                                             'scancontext+map'}
    assert set(out['recovery']) == set(out['mcl']['continuous'])
    # the snapshot method of a run of the finished methods alone (no snapshots kept)
    assert result.snapshot_method == 'scancontext' and result.snapshot_plan == {}
    pngs = write_plots(tmp_path, result, building, cfg)     # the figures still draw
    assert 'recall_curves.png' in pngs and not any(p.startswith('particles') for p in pngs)


def test_ctrl_c_before_any_method_finished_propagates(setup):
    cfg, building, sequences, _ = setup
    with pytest.raises(KeyboardInterrupt):
        evaluate(building, sequences,
                 {'decoder_conf': InterruptedSource(OracleSource(sequences), after=0)}, cfg,
                 seed=5, progress=False)
