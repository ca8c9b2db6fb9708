"""The results page puts our evaluation next to the paper's rows of the matching dataset."""

from __future__ import annotations

import json

import pytest

from mesh_mcl_ros.evaluation import results_page


def _results(tmp_path):
    pr = {'recall@4': 0.9, 'recall@2': 0.8, 'recall@1': 0.61, 'recall@0.5': 0.3,
          'recall@0.25': 0.1, 'recall@0.1': 0.0, 'mean_error_m': 1.234}
    mcl = dict(pr, median_yaw_error_deg=0.5)
    r = {'place_recognition': {'random': pr, 'decoder_conf': pr},
         'mcl': {'continuous': {'decoder_conf': mcl, 'decoder_conf+map': dict(mcl, **{
             'recall@1': 0.97}), 'decoder': dict(mcl, **{'recall@1': 0.42})},
                 'reinit': {'decoder_conf': mcl, 'decoder_conf+map': mcl}},
         'recovery': {'decoder_conf': {'with_injection': {'recovered_fraction': 1.0},
                                       'without_injection': {'recovered_fraction': 0.2}}},
         'meta': {'world': 'hall', 'num_trajectories': 5, 'steps_per_trajectory': [120] * 5,
                  'rate_hz': 1.0, 'as_built': 'light', 'seed': 1, 'elapsed_s': 120.0,
                  'command': 'mesh-mcl evaluate --world hall --model m.pt'}}
    d = tmp_path / 'eval_hall'
    d.mkdir()
    (d / 'results.json').write_text(json.dumps(r))
    return d


def test_page_has_paper_and_our_rows(tmp_path):
    d = _results(tmp_path)
    log = tmp_path / 'train_log.csv'
    log.write_text('epoch,seconds\n1,1800\n2,1200\n')
    out = tmp_path / 'page.md'
    assert results_page.main(['--run', f'hall={d}', '--train', f'hall={log}',
                              '--out', str(out)]) == 0
    text = out.read_text()
    # the paper's Hilti row of the confidence decoder (Table II, Continuous / Reinit R@1 m)
    assert '| paper (Hilti) | Transformer Decoder w/ Confidence Pred. | 0.99 / 0.89 | ' \
           '0.99 / 0.89 | 0.91 / 0.89 |' in text
    assert '| **ours (hall)** | Transformer Decoder w/ Confidence Pred. | 0.90 | 0.80 | 0.61 |' \
        in text
    assert '+ map likelihood + registration | 0.90 / 0.90 | 0.80 / 0.80 | 0.97 / 0.61' in text
    # summary: no diffusion row, the plain decoder's 0.42 in the baselines' column
    assert '| hall | light | 0.61 | 0.97 | 0.95 | 0.91 (Hilti) | – / – / 0.42 |' in text
    assert '| hall | 50 |' in text and '600 steps' in text
    assert 'mesh-mcl evaluate --world hall --model m.pt' in text
    assert ("with / without injection; map rows score the filter's estimate): "
            'Transformer Decoder w/ Confidence Pred. 1.00 / 0.20') in text


def test_the_model_free_search_gets_its_map_row_and_summary_column(tmp_path):
    """``mesh-mcl evaluate --locate``: a ``locate+map`` row in Table II, none in Table I,
    its Continuous Recall@1 m in the summary's last column, its search figures below."""
    d = _results(tmp_path)
    r = json.loads((d / 'results.json').read_text())
    row = dict(r['mcl']['continuous']['decoder_conf'], **{'recall@1': 0.88})
    r['mcl']['continuous']['locate+map'] = row
    r['mcl']['reinit']['locate+map'] = dict(row, **{'recall@1': 0.75})
    r['meta']['search'] = {'searches': 71, 'failures': 0, 'median_s': 4.2, 'total_s': 300.0,
                           'within_0.25m': 0.95, 'within_1m': 0.97}
    (d / 'results.json').write_text(json.dumps(r))
    out = tmp_path / 'page.md'
    assert results_page.main(['--run', f'hall={d}', '--out', str(out)]) == 0
    text = out.read_text()
    assert ('| **ours (hall)** | Single-scan search, no model + map likelihood + registration '
            '| 0.90 / 0.90 | 0.80 / 0.80 | 0.88 / 0.75 |') in text
    table1 = text.split('### Table I')[1].split('### Table II')[0]
    assert 'Single-scan search' not in table1
    assert text.split('\n| hall | light |')[1].split('\n')[0].endswith('| 0.88 |')
    assert '71 scans searched' in text and '4.2 s median a search' in text


def test_missing_results_is_an_error(tmp_path, capsys):
    assert results_page.main(['--run', f'x={tmp_path}', '--out', str(tmp_path / 'p.md')]) == 1
    assert 'no results.json' in capsys.readouterr().err


def test_the_bar_shows_only_for_the_as_built_variant_it_is_set_for(tmp_path):
    d = _results(tmp_path)
    r = json.loads((d / 'results.json').read_text())
    r['meta']['as_built'] = 'heavy'
    (d / 'results.json').write_text(json.dumps(r))
    out = tmp_path / 'page.md'
    assert results_page.main(['--run', f'hall (heavy)={d}', '--out', str(out)]) == 0
    assert '| hall (heavy) | heavy | 0.61 | 0.97 | – | 0.91 (Hilti) |' in out.read_text()


def test_a_mesh_run_gets_its_bar_from_the_first_word_of_its_row_name(tmp_path):
    # an IFC evaluation has no world in its meta: 'fzk_haus, retrained' is the FZK-Haus
    d = _results(tmp_path)
    r = json.loads((d / 'results.json').read_text())
    r['meta']['world'] = None
    (d / 'results.json').write_text(json.dumps(r))
    out = tmp_path / 'page.md'
    assert results_page.main(['--run', f'fzk_haus, retrained (fp32)={d}',
                              '--out', str(out)]) == 0
    assert '| fzk_haus, retrained (fp32) | light | 0.61 | 0.97 | 0.90 | – |' in out.read_text()


def test_curves_draws_every_training_log_and_the_page_shows_it(tmp_path):
    d = _results(tmp_path)
    logs = []
    for i, name in enumerate(('a', 'b')):
        log = tmp_path / f'{name}.csv'
        log.write_text('epoch,seconds,val_recall@1,val_mean_error_m\n'
                       f'1,60,0.{i + 1},5.0\n2,60,0.{i + 3},4.0\n')
        logs += ['--train', f'{name}={log}']
    out = tmp_path / 'docs' / 'page.md'
    png = tmp_path / 'docs' / 'img' / 'curves.png'
    assert results_page.main(['--run', f'hall={d}', *logs, '--curves', str(png),
                              '--out', str(out)]) == 0
    assert png.stat().st_size > 10_000
    text = out.read_text()
    assert '![learning curves](img/curves.png)' in text
    assert '| a | 2 |' in text and '| b | 2 |' in text     # minutes: 2 x 60 s each


def test_curves_without_training_logs_is_an_error(tmp_path):
    d = _results(tmp_path)
    with pytest.raises(SystemExit) as e:
        results_page.main(['--run', f'hall={d}', '--curves', str(tmp_path / 'c.png'),
                           '--out', str(tmp_path / 'p.md')])
    assert e.value.code == 2
    assert not (tmp_path / 'c.png').exists()


def test_runs_older_than_the_storey_hedge_regenerate_with_it_off():
    from mesh_mcl_ros.evaluation.results_page import regenerate_commands
    off = ('filter.map_inject_storeys=0 filter.map_storey_test_beams=0 '
           'eval.scancontext_heading=false')
    old = {'command': 'mesh-mcl evaluate --world site --model m.pt --json'}
    assert regenerate_commands(old) == [old['command'] + f' --set {off}']
    joined = {'commands': ['mesh-mcl evaluate --world x --set eval.seed=2 --json']}
    assert regenerate_commands(joined) == [
        f'mesh-mcl evaluate --world x --set {off} eval.seed=2 --json']
    hedged = {'command': 'mesh-mcl evaluate --world site', 'map_inject_storeys': 0.5}
    assert regenerate_commands(hedged) == [
        'mesh-mcl evaluate --world site --set filter.map_storey_test_beams=0 '
        'eval.scancontext_heading=false']
    new = {'command': 'mesh-mcl evaluate --world site', 'map_inject_storeys': 0.5,
           'map_storey_test_beams': 512, 'scancontext_heading': True}
    assert regenerate_commands(new) == ['mesh-mcl evaluate --world site']
    # a merged run: each call regenerates from what it recorded
    mixed = {'commands': ['mesh-mcl evaluate --world s', 'mesh-mcl evaluate --world s --set a=1'],
             'call_keys': [['map_inject_storeys', 'map_storey_test_beams',
                            'scancontext_heading'],
                           ['map_inject_storeys', 'scancontext_heading']],
             'map_storey_test_beams': 0}
    assert regenerate_commands(mixed) == [
        'mesh-mcl evaluate --world s',
        'mesh-mcl evaluate --world s --set filter.map_storey_test_beams=0 a=1']


def test_current_runs_open_the_page_with_the_bar_verdict(tmp_path):
    """``--current NAME``: where the project stands, in its own table before every run's,
    with which filter meets the bar; the page's own command moves to its end."""
    d = _results(tmp_path)
    out = tmp_path / 'page.md'
    assert results_page.main(['--run', f'hall={d}', '--run', f'hall, older={d}',
                              '--current', 'hall', '--out', str(out)]) == 0
    text = out.read_text()
    stands = text.split('## Where it stands')[1].split('## Summary')[0]
    # paper filter 0.61, map mode 0.97 against the hall's bar 0.95
    assert '| hall | light | 0.61 | 0.97 | 0.95 |' in stands and stands.rstrip().endswith(
        '| map mode |')
    assert 'hall, older' not in stands and '| hall, older | light |' in text
    assert text.index('## How this page was made') > text.index('## What these numbers')
    assert results_page.bar_met({'decoder_conf': {'recall@1': 0.96},
                                 'decoder_conf+map': {'recall@1': 0.97}}, 0.95) == 'both'
    assert results_page.bar_met({'decoder_conf': {'recall@1': 0.5}}, 0.95) == 'neither'
    assert results_page.bar_met({'decoder_conf': {'recall@1': 0.5}}, None) == '–'


def test_current_must_name_a_run(tmp_path, capsys):
    d = _results(tmp_path)
    with pytest.raises(SystemExit):
        results_page.main(['--run', f'hall={d}', '--current', 'site',
                           '--out', str(tmp_path / 'p.md')])
    assert "--current site: no --run named 'site'" in capsys.readouterr().err
    assert not (tmp_path / 'p.md').exists()
