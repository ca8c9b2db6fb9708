"""``mesh-mcl bench``: performance benchmarks, one module per group.

Each group module under ``mesh_mcl_ros.bench`` exposes ``run(quick: bool) -> dict`` returning
its figures (keys listed in DESIGN.md). Timings are medians over repeated runs; ratios are
measured side by side in one process.
"""

#: group name -> module under mesh_mcl_ros.bench
GROUPS = {
    'sim': 'sim',
    'floors': 'floors',
    'model': 'model',
    'train': 'train',
    'filter': 'filter',
    'node': 'node',
}
