"""Where and when a filter goes wrong: the misses of an evaluation's ``walks.csv.gz``.

A *miss* is a run of consecutive scored steps of one walk whose position error exceeds a
radius (the Recall radius, 1 m by default). Each is told apart by what was lost: ``storey``
when most of its steps are on a wrong storey with x, y within the radius (the right place one
floor off -- the storey hedge's and the storey test's business), ``place`` otherwise (the
cloud is somewhere else on the floor plan). ``mesh-mcl misses DIR`` prints them; the numbers
are the same as the tables' (Recall = 1 - missed steps / scored steps).
"""

from __future__ import annotations

import csv
from dataclasses import asdict, dataclass
import gzip
from pathlib import Path

import numpy as np

from mesh_mcl_ros.errors import InputError
from mesh_mcl_ros.evaluation.report import WALKS_COLUMNS, WALKS_FILE

#: Kinds of miss.
STOREY, PLACE = 'storey', 'place'


@dataclass(frozen=True)
class Miss:
    """One run of missed steps: walk (0-based), first and last scored step (1-based), how
    many scored steps, their mean error (m), the share of them on a wrong storey, the kind
    (:data:`STOREY` or :data:`PLACE`) and the true x, y (m) where it began."""

    walk: int
    first_step: int
    last_step: int
    steps: int
    mean_error_m: float
    wrong_storey: float
    kind: str
    x: float
    y: float


@dataclass(frozen=True)
class MethodMisses:
    """The misses of one method in one mode, and what they add up to."""

    mode: str
    method: str
    scored: int
    recall: float
    wrong_storey: float
    misses: list[Miss]

    def lost_to(self, kind: str) -> int:
        """Scored steps missed in misses of ``kind``."""
        return sum(m.steps for m in self.misses if m.kind == kind)


def read_walks(path: str | Path) -> list[dict]:
    """The rows of a ``walks.csv.gz`` (or of the one in the folder ``path``).

    Raises:
        InputError: no such file, or not a walks file (its columns differ).
    """
    path = Path(path)
    if path.is_dir():
        path = path / WALKS_FILE
    if not path.is_file():
        raise InputError(f'{path} does not exist: mesh-mcl evaluate --out DIR writes '
                         f'DIR/{WALKS_FILE} (since 2026-12-24)')
    with gzip.open(path, 'rt', newline='') as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != WALKS_COLUMNS:
            raise InputError(f'{path} is not a walks file: columns {reader.fieldnames}')
        return list(reader)


def misses(rows: list[dict], mode: str = 'continuous', radius_m: float = 1.0
           ) -> list[MethodMisses]:
    """Per method of ``mode`` (``place``, ``continuous`` or ``reinit``), in file order, the
    runs of steps with an error above ``radius_m``."""
    if radius_m <= 0:
        raise InputError(f'the radius must be > 0 m, got {radius_m}')
    out = []
    methods = list(dict.fromkeys(r['method'] for r in rows if r['mode'] == mode))
    for method in methods:
        mine = [r for r in rows if r['mode'] == mode and r['method'] == method]
        err = np.array([float(r['error_m']) for r in mine])
        wrong = np.array([r['truth_storey'] != r['est_storey'] for r in mine])
        flat = np.hypot(*(np.array([[float(r[f'est_{a}']) - float(r[f'truth_{a}'])
                                     for r in mine] for a in 'xy'])))
        walk = np.array([int(r['walk']) for r in mine])
        found = []
        bad = err > radius_m
        i = 0
        while i < len(mine):
            if not bad[i]:
                i += 1
                continue
            j = i
            while j + 1 < len(mine) and bad[j + 1] and walk[j + 1] == walk[i]:
                j += 1
            seg = slice(i, j + 1)
            storey = wrong[seg].mean() > 0.5 and np.median(flat[seg]) <= radius_m
            found.append(Miss(int(walk[i]), int(mine[i]['step']), int(mine[j]['step']),
                              j - i + 1, float(err[seg].mean()), float(wrong[seg].mean()),
                              STOREY if storey else PLACE, float(mine[i]['truth_x']),
                              float(mine[i]['truth_y'])))
            i = j + 1
        out.append(MethodMisses(mode, method, len(mine), float(np.mean(~bad)) if len(mine)
                                else float('nan'), float(wrong.mean()) if len(mine)
                                else float('nan'), found))
    return out


def to_json(found: list[MethodMisses]) -> dict:
    """``{method: {...}}`` of :func:`misses` (plain types)."""
    return {m.method: {'mode': m.mode, 'scored': m.scored, 'recall': m.recall,
                       'wrong_storey': m.wrong_storey,
                       'lost_to_storey': m.lost_to(STOREY), 'lost_to_place': m.lost_to(PLACE),
                       'misses': [asdict(x) for x in m.misses]} for m in found}


def report(found: list[MethodMisses], radius_m: float, longest: int = 5) -> str:
    """Plain text: per method its recall, the missed steps by kind and its ``longest``
    misses."""
    lines = []
    for m in found:
        missed = m.scored - round(m.recall * m.scored)
        lines.append(f'{m.method} ({m.mode}): Recall@{radius_m:g} m {m.recall:.3f} of '
                     f'{m.scored} steps; {missed} missed: {m.lost_to(STOREY)} on a wrong '
                     f'storey at the right x, y, {m.lost_to(PLACE)} elsewhere '
                     f'({len(m.misses)} misses)')
        for x in sorted(m.misses, key=lambda x: -x.steps)[:longest]:
            lines.append(f'  walk {x.walk} steps {x.first_step}-{x.last_step} ({x.steps}): '
                         f'{x.kind}, mean error {x.mean_error_m:.1f} m, from x, y '
                         f'{x.x:.1f}, {x.y:.1f}')
    return '\n'.join(lines) + '\n'
