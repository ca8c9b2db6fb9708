"""Two evaluations of the same queries join into one set of tables, and only then."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from mesh_mcl_ros.evaluation import results_page
from mesh_mcl_ros.evaluation.merge import merge_results, MergeError

#: A committed five-method evaluation: split in two and joined again it must come back whole.
APARTMENT = Path(__file__).resolve().parents[1] / 'docs' / 'results' / 'apartment' / 'results.json'


def _split(full: dict, methods: set[str]) -> dict:
    """``full`` restricted to the baselines and ``methods`` (as one evaluate call writes it)."""
    keep = {'random', 'scancontext'} | methods
    keep |= {m + '+map' for m in keep}
    out = copy.deepcopy(full)
    out['place_recognition'] = {k: v for k, v in full['place_recognition'].items() if k in keep}
    out['recovery'] = {k: v for k, v in full['recovery'].items() if k in keep}
    out['mcl'] = {mode: {k: v for k, v in rows.items() if k in keep}
                  for mode, rows in full['mcl'].items()}
    out['meta']['methods'] = [m for m in full['meta']['methods'] if m in keep]
    out['meta']['command'] = 'evaluate ' + ' '.join(sorted(methods))
    out['meta']['elapsed_s'] = 100.0
    return copy.deepcopy(out)  # no row shared with the other half


@pytest.fixture
def halves():
    full = json.loads(APARTMENT.read_text())
    return full, _split(full, {'decoder_conf'}), _split(full, {'decoder', 'diffusion'})


def test_two_halves_join_into_the_full_tables(halves):
    full, base, extra = halves
    merged = merge_results(base, extra)
    for key in ('place_recognition', 'mcl', 'recovery'):
        assert json.dumps(merged[key], sort_keys=True) == json.dumps(full[key], sort_keys=True)
    assert merged['place_recognition']['diffusion']['recall@1'] == pytest.approx(0.07, abs=0.005)
    assert set(merged['meta']['methods']) == set(full['meta']['methods'])
    assert merged['meta']['commands'] == ['evaluate decoder_conf', 'evaluate decoder diffusion']
    assert merged['meta']['elapsed_s'] == 200.0
    assert 'diffusion' not in base['place_recognition']  # the inputs are not modified


def test_a_shared_row_that_differs_is_refused(halves):
    _, base, extra = halves
    extra['mcl']['continuous']['scancontext']['recall@1'] += 0.01
    with pytest.raises(MergeError, match='mcl/continuous/scancontext differs'):
        merge_results(base, extra)


@pytest.mark.parametrize('key, value', [('seed', 2), ('as_built', 'heavy'),
                                        ('mesh_fingerprint', 'abc'), ('num_queries', 599)])
def test_other_queries_are_refused(halves, key, value):
    _, base, extra = halves
    extra['meta'][key] = value
    with pytest.raises(MergeError, match=f'meta.{key} differs'):
        merge_results(base, extra)


def test_a_field_older_runs_lack_counts_as_the_value_they_ran_with(halves):
    """A run from before ``map_focus_beams`` existed merges with a later one that recorded
    it off (0), and is refused next to one that had it on."""
    _, base, extra = halves
    base['meta'].pop('map_focus_beams', None)
    extra['meta']['map_focus_beams'] = 0
    assert 'diffusion' in merge_results(base, extra)['place_recognition']
    extra['meta']['map_focus_beams'] = 64
    with pytest.raises(MergeError, match=r'meta.map_focus_beams differs \(0 vs 64\)'):
        merge_results(base, extra)


def test_the_merge_keeps_what_each_call_recorded(halves):
    """An older extra call lacks ``map_storey_test_beams`` (it ran without the test): the
    joined run still knows that, call by call, so its command regenerates with the test off."""
    _, base, extra = halves
    base['meta']['map_storey_test_beams'] = 0
    extra['meta'].pop('map_storey_test_beams', None)
    joined = merge_results(base, extra)
    assert [('map_storey_test_beams' in k) for k in joined['meta']['call_keys']] == [True, False]
    again = merge_results(joined, _without(extra, 'diffusion'))
    assert len(again['meta']['call_keys']) == len(again['meta']['commands']) == 3
    commands = results_page.regenerate_commands(joined['meta'])
    assert 'map_storey_test_beams=0' not in commands[0]
    assert 'filter.map_storey_test_beams=0' in commands[1]


def _without(results: dict, method: str) -> dict:
    out = copy.deepcopy(results)
    for table in (out['place_recognition'], out['recovery'], *out['mcl'].values()):
        for key in (method, method + '+map'):
            table.pop(key, None)
    return out


def test_runs_without_a_shared_row_are_refused(halves):
    _, base, extra = halves
    for rows in [extra['place_recognition'], extra['recovery'], *extra['mcl'].values()]:
        for k in [k for k in rows if k.split('+')[0] in ('random', 'scancontext')]:
            del rows[k]
    with pytest.raises(MergeError, match='share no row'):
        merge_results(base, extra)


def test_results_page_add_shows_the_joined_rows_and_both_commands(halves, tmp_path):
    _, base, extra = halves
    for name, r in (('base', base), ('extra', extra)):
        (tmp_path / name).mkdir()
        (tmp_path / name / 'results.json').write_text(json.dumps(r))
    out = tmp_path / 'page.md'
    assert results_page.main(['--run', f'apartment={tmp_path / "base"}',
                              '--add', f'apartment={tmp_path / "extra"}',
                              '--out', str(out)]) == 0
    text = out.read_text()
    # (the committed apartment run predates the storey hedge and the storey test: its
    # commands switch them off, and ScanContext's own heading too)
    off = ('filter.map_inject_storeys=0 filter.map_storey_test_beams=0 '
           'eval.scancontext_heading=false')
    assert (f'evaluate decoder_conf --set {off}\n'
            f'evaluate decoder diffusion --set {off}') in text
    assert 'in 2 calls on the same queries' in text
    # the diffusion row of Table I comes from the second call: Recall@1 m 0.07
    assert '| **ours (apartment)** | Diffusion | ' in text
    # the recovery line lists the joined rows in the paper's order, not call by call
    rec = next(line for line in text.splitlines() if line.startswith('Recovery'))
    assert rec.index('Diffusion 0.30') < rec.index('Transformer Decoder 0.80') \
        < rec.index('Confidence Pred. 1.00') < rec.index('Random + map likelihood 0')
    extra['meta']['seed'] = 5
    (tmp_path / 'extra' / 'results.json').write_text(json.dumps(extra))
    assert results_page.main(['--run', f'apartment={tmp_path / "base"}',
                              '--add', f'apartment={tmp_path / "extra"}',
                              '--out', str(out)]) == 1
    with pytest.raises(SystemExit):
        results_page.main(['--run', f'apartment={tmp_path / "base"}',
                           '--add', f'hall={tmp_path / "extra"}', '--out', str(out)])


def test_tables_bold_the_best_paper_filter_row_and_the_best_map_row_apart(halves):
    """The map-mode rows beat every paper-filter row; bolding them together would never mark
    the paper-filter winner, the row comparable with the paper."""
    from mesh_mcl_ros.evaluation.report import mcl_table

    full, _, _ = halves
    cont, reinit = full['mcl']['continuous'], full['mcl']['reinit']
    lines = {line.split(' | ')[1]: line for line in mcl_table(cont, reinit, 'x').splitlines()[2:]}
    best_paper = max((m for m in cont if not m.endswith('+map')),
                     key=lambda m: cont[m]['recall@1'])
    assert best_paper == 'decoder_conf'
    conf = lines['Transformer Decoder w/ Confidence Pred.']
    assert f"**{cont['decoder_conf']['recall@1']:.2f}**" in conf
    assert '**' not in lines['Random']


def test_rounding_of_another_cpu_merges_and_a_real_difference_does_not(halves):
    """Across CPUs of another SIMD width the baselines' errors differ in the 11th-16th digit
    (measured: 3.3e-11 relative on a yaw error); that merges, keeping the base's value, while
    a difference a changed query would make (1e-6 relative on an error) is refused."""
    _, base, extra = halves
    row = extra['mcl']['reinit']['scancontext+map']
    want = base['mcl']['reinit']['scancontext+map']['median_yaw_error_deg']
    row['median_yaw_error_deg'] = want * (1 + 3.3e-11)
    merged = merge_results(base, extra)
    assert merged['mcl']['reinit']['scancontext+map']['median_yaw_error_deg'] == want
    row['median_yaw_error_deg'] = want * (1 + 1e-6)
    with pytest.raises(MergeError, match='mcl/reinit/scancontext\\+map differs'):
        merge_results(base, extra)


def test_a_method_interrupted_in_one_call_and_evaluated_in_the_other_is_not_missing(halves):
    full, _, _ = halves
    base = _split(full, {'decoder'})
    base['meta']['interrupted'] = 'decoder_conf'
    base['meta']['missing'] = {'decoder_conf': 'interrupted (Ctrl-C) while it ran',
                               'diffusion': 'interrupted (Ctrl-C) before it ran'}
    extra = _split(full, {'decoder_conf'})
    extra['meta']['missing'] = {'diffusion': 'no diffusion model given'}
    merged = merge_results(base, extra)
    assert 'interrupted' not in merged['meta']
    assert merged['meta']['missing'] == {'diffusion': 'interrupted (Ctrl-C) before it ran'}
    extra['meta']['interrupted'] = 'diffusion'          # the second call interrupted too
    assert merge_results(base, extra)['meta']['interrupted'] == 'diffusion'
