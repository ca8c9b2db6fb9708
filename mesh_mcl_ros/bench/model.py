"""``model`` benchmark group: observation-model latency, one scan -> MoG, batch 1.

The product (``model_call_ms_p50``): the shipped model ``mesh_mcl_ros/assets/apartment.pt``
when present (else an untrained export of the default config -- latency does not depend on the
weights) with everything a call does in the node: resampling, the heading search, grouping,
the network on every candidate heading (``model_candidates`` of them), and the map
verification of the candidates against the apartment mesh; ``model_call_ms_p50_no_verify``
without the verification, ``model_call_ms_p50_fp32`` in float32. A profile of one call:
``profile_prepare_ms``, ``profile_heading_ms`` (normals + histogram correlation),
``profile_grouping_ms`` (farthest points + balls, once for all candidates),
``profile_network_ms`` (encoder + decoder over the candidate batch), ``profile_verify_ms``.

Side by side, the paper's configuration (``config/paper.yaml``: 4096 points, the full-size
network, sensor-frame scans, one candidate): ``model_call_ms_p50_paper`` and
``model_params_paper``; the diffusion baseline at the default config:
``diffusion_call_ms_p50`` and ``diffusion_vs_decoder_latency_ratio``. Everything runs with the
product defaults (``model.inference_threads`` = 1, reported as ``model_threads``) except
``model_call_ms_p50_default_threads`` (torch's default thread count, ``torch_default_threads``;
on a shared 2-core machine OpenMP threads stall each other). The scan is simulated in the
``apartment`` world (4096 points, as the paper's preprocessing gives them).
"""

from __future__ import annotations

from pathlib import Path
import tempfile
import time

import numpy as np
import torch

from mesh_mcl_ros.bench.timing import median_ms
from mesh_mcl_ros.config import ASSETS_DIR, Config
from mesh_mcl_ros.model import grouping
from mesh_mcl_ros.model.export import build_metadata, export_model
from mesh_mcl_ros.model.network import build_model, count_parameters
from mesh_mcl_ros.model.observation import ObservationModel
from mesh_mcl_ros.model.precision import autocast

#: World the benchmark scan is simulated in.
BENCH_WORLD = 'apartment'
#: The shipped model measured when present.
SHIPPED_MODEL = ASSETS_DIR / 'apartment.pt'


def _building():
    from mesh_mcl_ros.mesh import Building
    from mesh_mcl_ros.worlds import load_building_mesh

    return Building.from_mesh(load_building_mesh(BENCH_WORLD), Config())


def _scan(building) -> np.ndarray:
    from mesh_mcl_ros.config import PreprocessConfig
    from mesh_mcl_ros.lidar import get_pattern, LidarSimulator

    cfg = Config()
    sim = LidarSimulator(building.mesh_map, get_pattern(cfg.sensor), cfg.noise)
    rng = np.random.default_rng(0)
    return sim.scan(building.sampler.sample(1, rng)[0], rng, PreprocessConfig(num_points=4096))


def _exported(cfg: Config, folder: Path, name: str, building) -> Path:
    from mesh_mcl_ros.walls import mesh_wall_histogram

    torch.manual_seed(0)
    net = build_model(cfg.model)
    center = building.mesh_map.bounds.mean(axis=0)
    net.set_normalization(torch.as_tensor(center), 10.0)
    mm = building.mesh_map
    meta = build_metadata(cfg, mm.fingerprint, 1000.0, list(center), 10.0, None,
                          mesh_wall_histogram(mm.vertices, mm.faces))
    return export_model(net, folder / name, meta)


def _profile(model: ObservationModel, scan: np.ndarray, repeats: int) -> dict:
    from mesh_mcl_ros.model.candidates import run_candidates
    from mesh_mcl_ros.model.verify import verify

    mc, hc = model.config.model, model.config.heading
    pts = model.prepare(scan)
    yaws = model.candidate_yaws(pts)
    groups = grouping.group_cloud(pts, mc.sa_npoints, mc.sa_radii, mc.sa_nsamples)

    def network():
        def embed(p, f, b):
            with autocast(model.precision, model.device):
                return model.module.embed_grouped(p, f, b)
        with torch.inference_mode():
            return run_candidates(embed, lambda e: model.module.head_outputs(e.float()),
                                  [pts], [groups], [yaws], 0.1, model.has_confidence)[0]

    mog = network()
    return {
        'model_candidates': int(len(yaws)),
        'profile_prepare_ms': median_ms(lambda: model.prepare(scan), repeats),
        'profile_heading_ms': median_ms(lambda: model.candidate_yaws(pts), repeats),
        'profile_grouping_ms': median_ms(lambda: grouping.group_cloud(
            pts, mc.sa_npoints, mc.sa_radii, mc.sa_nsamples), repeats),
        'profile_network_ms': median_ms(network, repeats),
        'profile_verify_ms': median_ms(lambda: verify(mog, pts, model.mesh_map, hc), repeats),
    }


def run(quick: bool) -> dict:
    from mesh_mcl_ros.bench.train import _paper_config

    repeats = 5 if quick else 30
    building = _building()
    scan = _scan(building)
    cfg = Config()
    paper = _paper_config()
    diff = Config()
    diff.model.head = 'diffusion'
    out: dict = {
        'model_params': count_parameters(build_model(cfg.model)),
        'model_params_paper': count_parameters(build_model(paper.model)),
    }
    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        shipped = SHIPPED_MODEL.is_file()
        dec_path = SHIPPED_MODEL if shipped else _exported(cfg, folder, 'decoder.pt', building)
        out['model_file'] = 'shipped' if shipped else 'untrained default'
        paper_path = _exported(paper, folder, 'paper.pt', building)
        diff_path = _exported(diff, folder, 'diffusion.pt', building)
        try:
            many = ObservationModel.load(dec_path, threads=0, mesh_map=building.mesh_map)
            out['torch_default_threads'] = threads
            out['model_call_ms_p50_default_threads'] = median_ms(lambda: many.predict(scan),
                                                                 repeats, warmup=3)
            t0 = time.perf_counter()
            model = ObservationModel.load(dec_path, mesh_map=building.mesh_map)
            out['model_load_s'] = time.perf_counter() - t0
            out['model_precision'] = model.precision
            out['model_threads'] = torch.get_num_threads()
            dec_ms = median_ms(lambda: model.predict(scan), repeats, warmup=3)
            out['model_call_ms_p50'] = dec_ms
            bare = ObservationModel.load(dec_path)
            out['model_call_ms_p50_no_verify'] = median_ms(lambda: bare.predict(scan),
                                                           repeats, warmup=3)
            fp32 = ObservationModel.load(dec_path, precision='fp32',
                                         mesh_map=building.mesh_map)
            out['model_call_ms_p50_fp32'] = median_ms(lambda: fp32.predict(scan), repeats,
                                                      warmup=3)
            pap = ObservationModel.load(paper_path)
            out['model_call_ms_p50_paper'] = median_ms(lambda: pap.predict(scan), repeats,
                                                       warmup=3)
            out['model_vs_paper_latency_ratio'] = dec_ms / out['model_call_ms_p50_paper']
            diffusion = ObservationModel.load(diff_path, mesh_map=building.mesh_map)
            diff_ms = median_ms(lambda: diffusion.predict(scan), repeats, warmup=3)
            out['diffusion_call_ms_p50'] = diff_ms
            out['diffusion_vs_decoder_latency_ratio'] = diff_ms / dec_ms
            out.update(_profile(model, scan, repeats))
        finally:
            torch.set_num_threads(threads)
    return out
