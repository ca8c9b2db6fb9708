"""``mesh-mcl evaluate --locate``: the localizer without a model in the evaluation harness.

The filter is seeded by the single-scan search (``mesh_mcl_ros.locate``) at every
(re-)initialisation and weighed by the map likelihood alone; it has map-mode rows only, and
recovers from a collapse by searching again ("with injection") or not at all ("without").
The building is the asymmetric L room, where one pose fits each scan.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mesh_mcl_ros import cli
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import ConfigError
from mesh_mcl_ros.evaluate import evaluate
from mesh_mcl_ros.evaluation import make_query_sequences
from mesh_mcl_ros.evaluation.mcl_runs import SeedRetry
from mesh_mcl_ros.evaluation.methods import Method, search_method
from mesh_mcl_ros.evaluation.report import tables_markdown
from mesh_mcl_ros.mesh import Building

from meshes import l_room
from test_evaluate import STEPS, tiny_config, UselessSource


@pytest.fixture(scope='module')
def searched():
    # a search again after 3 lost updates, so a collapsed filter recovers within the
    # 8-step recovery budget
    cfg = tiny_config().override(['locate.seed_retry_updates=3',
                                  'floors.check_normals=false'])  # solid boxes: faces out
    building = Building.from_mesh(l_room(), cfg)
    sequences = make_query_sequences(building, cfg, np.random.default_rng(7), progress=False)
    search = search_method(building.mesh_map, cfg)
    result = evaluate(building, sequences,
                      {'random': UselessSource(building, np.random.default_rng(3))}, cfg,
                      seed=5, progress=False, search=search)
    return cfg, building, sequences, result


def test_the_search_localizes_every_walk_without_a_model(searched):
    _, _, _, result = searched
    out = result.to_json()
    cont, reinit = out['mcl']['continuous'], out['mcl']['reinit']
    assert cont['locate+map']['recall@1'] >= 0.95
    # it is the search that finds the pose: the map likelihood from the uniform prior with
    # random injections finds half of it (0.5 on these walks)
    assert cont['locate+map']['recall@1'] >= cont['random+map']['recall@1'] + 0.3
    assert cont['locate+map']['recall@0.25'] >= 0.8
    assert reinit['locate+map']['recall@1'] >= 0.95
    assert cont['locate+map']['median_yaw_error_deg'] < 2.0
    # no MoG: no place-recognition row, no row with the paper's filter
    assert 'locate' not in out['place_recognition'] and 'locate' not in cont
    assert out['meta']['methods'] == ['random', 'locate']


def test_each_initialising_scan_is_searched_once_and_mostly_right(searched):
    _, _, sequences, result = searched
    s = result.meta['search']
    # Reinit starts at steps 1, 11, 21 of each walk (Continuous shares step 1), the
    # recovery runs search again; every scan at most once
    starts = {(i, t) for i in range(len(sequences)) for t in range(0, STEPS, 10)}
    assert s['searches'] >= len(starts)
    assert s['failures'] == 0 and s['within_1m'] >= 0.9 and s['within_0.25m'] >= 0.8
    assert s['median_s'] > 0 and s['total_s'] >= s['median_s']
    text = tables_markdown(result.to_json(), 'L room')
    assert 'Single-scan search, no model + map likelihood + registration' in text
    assert f'{s["searches"]} scans searched' in text


def test_a_collapsed_filter_recovers_by_searching_again_and_not_without(searched):
    _, _, _, result = searched
    rec = result.to_json()['recovery']['locate+map']
    assert rec['with_injection']['recovered_fraction'] == 1.0
    assert rec['without_injection']['recovered_fraction'] == 0.0


def test_the_search_needs_the_map_likelihood(searched):
    cfg, building, sequences, _ = searched
    off = Config.from_dict(cfg.to_dict()).override(['filter.map_likelihood=false'])
    with pytest.raises(ConfigError, match='map_likelihood'):
        evaluate(building, sequences, {}, off, progress=False,
                 search=search_method(building.mesh_map, off))


class _Filter:
    """What ``SeedRetry`` touches of a ParticleFilter: seed, initialize, lost."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.is_lost = True

    def seed(self, poses, weights) -> None:
        self.calls.append('seed')

    def initialize(self) -> None:
        self.calls.append('initialize')

    def lost(self, est) -> bool:
        return self.is_lost


def test_seed_retry_searches_at_starts_and_after_lost_updates_and_survives_failures():
    answers = iter([None, (np.zeros((1, 7)), np.ones(1)), None])
    asked = []

    def seeder(points):
        asked.append(len(asked))
        return next(answers)

    retry, pf = SeedRetry(Method('locate', None, False, seeder), 2), _Filter()
    # a failed search at the start falls back to the uniform prior
    assert retry.start(pf, None, fresh=True) is True and pf.calls == ['initialize']
    retry.record(pf, None)
    assert not retry.due()
    retry.record(pf, None)
    assert retry.due()                              # two lost updates: search again
    assert retry.start(pf, None, fresh=False) is True and pf.calls[-1] == 'seed'
    assert not retry.due()
    pf.is_lost = False
    for _ in range(3):
        retry.record(pf, None)
    assert not retry.due() and retry.start(pf, None, fresh=False) is False
    pf.is_lost = True
    retry.record(pf, None)
    retry.record(pf, None)
    # a failed retry leaves the particles and waits another two lost updates
    assert retry.start(pf, None, fresh=False) is False and pf.calls[-1] == 'seed'
    assert not retry.due() and len(asked) == 3
    # without a seeder only a fresh start touches the filter
    plain, pf2 = SeedRetry(Method('random', object()), 2), _Filter()
    assert plain.start(pf2, None, fresh=False) is False and pf2.calls == []
    assert plain.start(pf2, None, fresh=True) is True and pf2.calls == ['initialize']


def test_cli_locate_adds_the_map_rows_and_records_the_flag(tmp_path, capsys):
    mesh_path = tmp_path / 'l_room.ply'
    l_room().export(mesh_path)
    run = ['sensor.pattern=velodyne_vlp16', 'preprocess.num_points=256',
           'filter.num_particles=200', 'filter.dbscan_min_samples=20',
           'eval.scancontext_db_size=20', 'eval.recovery_trials=1',
           'eval.recovery_budget_steps=4', 'eval.plot_snapshots=2',
           'floors.check_normals=false']
    code = cli.main(['evaluate', '--mesh', str(mesh_path), '--locate', '--quick', '--steps',
                     '10', '--trajectories', '1', '--as-built', 'none', '--json',
                     '--no-plots', '--set', *run])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    assert set(printed['place_recognition']) == {'random', 'scancontext'}
    assert 'locate+map' in printed['mcl']['continuous']
    assert printed['mcl']['continuous']['locate+map']['recall@1'] >= 0.9
    assert printed['meta']['search']['searches'] >= 1
    assert '--locate' in printed['meta']['command']
    # refused before any simulation, with the setting to change
    assert cli.main(['evaluate', '--mesh', str(mesh_path), '--locate', '--quick', '--set',
                     'filter.map_likelihood=false']) == 1
    assert 'filter.map_likelihood=true' in capsys.readouterr().err
