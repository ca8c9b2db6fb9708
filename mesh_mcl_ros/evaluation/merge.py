"""One set of tables from two evaluations of the same queries.

A model trained later (an ablation, a retrained head) is evaluated in its own
``mesh-mcl evaluate`` call; its rows belong in the same Tables I and II as the earlier run's,
and re-running the earlier models only to get one file costs minutes and needs their model
files. :func:`merge_results` joins two ``results.json`` when -- and only when -- they scored
the same queries: the same building (mesh fingerprint), as-built variant, seed, walks, query
sensor and filter schedule, checked field by field. As a direct proof, every row the two runs
share (the baselines, ``random`` and ``scancontext``, are in every run and draw from their own
seeded stream) must be identical: integers exactly, floats to :data:`FLOAT_REL_TOL` (a
recall, a fraction of a few hundred queries, cannot move by less than 1e-4). On one machine
they agree to the last digit; across CPUs of another SIMD width numpy's vectorised sums and
angle functions round differently in the 11th-16th significant digit (2026-12-23: an
AVX-512 and an AVX2 machine, every recall equal, yaw errors up to 3e-11 relative apart).
A difference beyond that means the queries, the config or the code moved between the
calls, and the merge is refused.

The merged ``meta`` keeps both commands (``commands``), the meta keys each call recorded
(``call_keys``) and the summed ``elapsed_s``; its ``command`` is the first run's. The
figures are not merged: each run's PNGs show its own methods.
"""

from __future__ import annotations

import copy
import math
from typing import Any

#: ``meta`` fields that must be equal for two runs to have scored the same queries.
SAME_QUERIES_KEYS = ('dataset', 'world', 'mesh', 'mesh_fingerprint', 'as_built', 'quick', 'seed',
                     'num_trajectories', 'steps_per_trajectory', 'num_queries', 'rate_hz',
                     'reinit_every', 'reinit_scored_steps', 'recovery', 'query_sensor',
                     'map_likelihood', 'map_inject_storeys', 'map_storey_weight',
                     'map_focus_beams', 'map_storey_test_beams')
#: The value a run recorded before its field existed (what the code then did): such a run
#: merges with a later one that records the same value.
ABSENT_MEANS = {'map_storey_weight': 0.0, 'map_focus_beams': 0, 'map_storey_test_beams': 0}


#: Relative tolerance of shared rows' errors (float fields that are not exact fractions):
#: far below any change of a query, a walk or a filter draw (which moves an error by 1e-4 and
#: more), above the rounding of another CPU's SIMD code paths (measured up to 3.3e-11).
FLOAT_REL_TOL = 1e-9
#: ... and ``FLOAT_REL_TOL * FLOAT_ABS_SCALE`` absolute, for values rounding round zero
#: (a yaw error of 1e-17 deg on one CPU, 0 on another): errors are metres and degrees.
FLOAT_ABS_SCALE = 1e-3


class MergeError(ValueError):
    """The two results did not score the same queries (the message says which field)."""


def _tables(results: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``{table path: {row: values}}`` for every per-method table of a results dict (the
    dicts themselves, so rows added to them land in ``results``; a table a run lacks is
    created empty)."""
    mcl = results.setdefault('mcl', {})
    out = {'place_recognition': results.setdefault('place_recognition', {}),
           'recovery': results.setdefault('recovery', {})}
    for mode in ('continuous', 'reinit'):
        out[f'mcl/{mode}'] = mcl.setdefault(mode, {})
    return out


def _equal(a: Any, b: Any, rel_tol: float = 0.0) -> bool:
    """Equality that treats NaN as equal to NaN (JSON round trips keep floats exact); with
    ``rel_tol`` two floats are equal within that relative tolerance (ints stay exact)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k], rel_tol) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y, rel_tol) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return math.isclose(a, b, rel_tol=rel_tol, abs_tol=rel_tol * FLOAT_ABS_SCALE) \
            if rel_tol else a == b
    return a == b


def _call_keys(meta: dict[str, Any]) -> list[list[str]]:
    """Per call of a (possibly merged) run's ``meta``: the keys it recorded."""
    if 'call_keys' in meta:
        return [list(k) for k in meta['call_keys']]
    return [sorted(k for k in meta if k != 'call_keys')]


def merge_results(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` with the method rows of ``extra`` that it lacks (see the module docstring).

    Raises:
        MergeError: a :data:`SAME_QUERIES_KEYS` field differs, a shared row differs, or the
        runs share no row to check against.
    """
    mb, me = base['meta'], extra['meta']
    for key in SAME_QUERIES_KEYS:
        a, b = (m.get(key, ABSENT_MEANS.get(key)) for m in (mb, me))
        if not _equal(a, b):
            raise MergeError(f'meta.{key} differs ({a!r} vs {b!r}): the two evaluations did '
                             'not score the same queries')
    out = copy.deepcopy(base)
    shared = 0
    tables = _tables(out)
    for path, extra_rows in _tables(copy.deepcopy(extra)).items():
        rows = tables[path]
        for row, values in extra_rows.items():
            if row in rows:
                if not _equal(rows[row], values, FLOAT_REL_TOL):
                    raise MergeError(f'{path}/{row} differs between the two runs: the queries, '
                                     'the config or the code changed between them')
                shared += 1
            else:
                rows[row] = values
    if shared == 0:
        raise MergeError('the two runs share no row (random and scancontext are in every run): '
                         'nothing proves they scored the same queries')
    meta = out['meta']
    meta['methods'] = list(mb['methods']) + [m for m in me['methods'] if m not in mb['methods']]
    meta['missing'] = {m: why for m, why in {**me.get('missing', {}),
                                             **mb.get('missing', {})}.items()
                       if m not in meta['methods']}
    # a method interrupted (Ctrl-C) in one call and evaluated in the other is no longer
    # missing; the first call's interruption that still is one is kept
    gone = [m.get('interrupted') for m in (mb, me)
            if m.get('interrupted') in meta['missing']]
    meta.pop('interrupted', None)
    if gone:
        meta['interrupted'] = gone[0]
    meta['models'] = {**me.get('models', {}), **mb.get('models', {})}
    meta['commands'] = (list(mb.get('commands', [mb.get('command', '')]))
                        + list(me.get('commands', [me.get('command', '')])))
    # the meta keys each call recorded, in the order of ``commands``: what a call lacks is
    # what the code did before the key existed (``results_page.regenerate_commands``)
    meta['call_keys'] = _call_keys(mb) + _call_keys(me)
    meta['elapsed_s'] = float(mb.get('elapsed_s', 0.0)) + float(me.get('elapsed_s', 0.0))
    if 'search' in me and 'search' not in mb:  # the --locate call's own figures
        meta['search'] = me['search']
    return out
