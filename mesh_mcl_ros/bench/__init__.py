"""``mesh-mcl bench``: performance benchmarks, one module per group.

Each group module under ``mesh_mcl_ros.bench`` exposes ``run(quick: bool) -> dict`` returning
its figures (keys listed in DESIGN.md). Timings are medians over repeated runs; ratios are
measured side by side in one process.
"""

#: group name -> module exposing ``run(quick)``. The node group lives under ``ros/`` because
#: it needs rclpy, which only ``mesh_mcl_ros.ros`` may import.
GROUPS = {
    'sim': 'mesh_mcl_ros.bench.sim',
    'floors': 'mesh_mcl_ros.bench.floors',
    'model': 'mesh_mcl_ros.bench.model',
    'train': 'mesh_mcl_ros.bench.train',
    'filter': 'mesh_mcl_ros.bench.filter',
    'locate': 'mesh_mcl_ros.bench.locate',
    'node': 'mesh_mcl_ros.ros.bench_node',
}
