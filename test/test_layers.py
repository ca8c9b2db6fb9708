"""The layer rules of docs/architecture.md, checked on every module's imports: a module
imports only its own layer and the layers above it; ``model`` only layer 1 (it never sees a
mesh or a LiDAR); ``filter`` / ``refine`` take of ``model`` only the MoG data type."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'mesh_mcl_ros'
LAYERS = {
    1: {'config', 'geometry', 'errors', 'walls'},
    2: {'mesh'},
    3: {'worlds', 'lidar', 'trajectories'},
    4: {'model'},
    5: {'filter', 'refine'},
    6: {'baselines', 'data', 'cached_data', 'train', 'evaluate', 'evaluation', 'metrics',
        'plots', 'localizer', 'locate', 'bench', 'assets'},
    7: {'ros'},
    8: {'commands', 'cli', 'demo'},
}
LAYER_OF = {name: layer for layer, names in LAYERS.items() for name in names}
#: Stricter rules than the layer number: ``{importer: allowed import prefixes}``.
ONLY = {
    'model': ('mesh_mcl_ros.config', 'mesh_mcl_ros.geometry', 'mesh_mcl_ros.errors',
              'mesh_mcl_ros.walls', 'mesh_mcl_ros.model'),
}
FORBIDDEN = {'filter': ('mesh_mcl_ros.model',), 'refine': ('mesh_mcl_ros.model',)}
ALLOWED_EXCEPTIONS = {'mesh_mcl_ros.model.mog'}


def package_imports(path: Path) -> list[tuple[str, int]]:
    """``(module, line)`` of every absolute ``mesh_mcl_ros.*`` import in ``path`` (lazy
    imports inside functions included)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = ([node.module] if isinstance(node, ast.ImportFrom) and node.level == 0
                 and node.module else [a.name for a in node.names]
                 if isinstance(node, ast.Import) else [])
        out += [(n, node.lineno) for n in names if n.startswith('mesh_mcl_ros.')]
    return sorted(out, key=lambda item: item[1])


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob('*.py') if p != PACKAGE / '__init__.py')


def test_every_module_has_a_layer():
    tops = {p.relative_to(PACKAGE).parts[0].removesuffix('.py') for p in modules()}
    assert tops - set(LAYER_OF) == set()


@pytest.mark.parametrize('path', modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_follow_the_layers(path):
    top = path.relative_to(PACKAGE).parts[0].removesuffix('.py')
    mine = LAYER_OF[top]
    bad = []
    for name, line in package_imports(path):
        target = name.split('.')[1]
        if LAYER_OF[target] > mine:
            bad.append(f'line {line}: {name} (layer {LAYER_OF[target]} below layer {mine})')
        if top in ONLY and not name.startswith(ONLY[top]):
            bad.append(f'line {line}: {name} ({top} imports only {", ".join(ONLY[top])})')
        if name.startswith(FORBIDDEN.get(top, ())) and name not in ALLOWED_EXCEPTIONS:
            bad.append(f'line {line}: {name} ({top} takes only the MoG type of model)')
    assert bad == []


def test_the_checker_sees_a_breach(tmp_path):
    """The scan finds lazy imports too (a test that cannot fail checks nothing)."""
    f = tmp_path / 'x.py'
    f.write_text('def f():\n    from mesh_mcl_ros.ros.bag_io import open_bag\n'
                 'import mesh_mcl_ros.mesh.walls\n')
    assert package_imports(f) == [('mesh_mcl_ros.ros.bag_io', 2), ('mesh_mcl_ros.mesh.walls', 3)]
