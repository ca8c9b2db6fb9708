"""``model`` benchmark group: observation-model latency (4096 points -> MoG, batch 1).

Keys: ``model_call_ms_p50`` (default precision: ``model.inference_precision`` = auto, bf16
autocast on AMX/AVX512-BF16 CPUs), ``model_call_ms_p50_fp32``, ``model_params`` (the default
confidence decoder; ``model_params_plain`` without the confidence token),
``diffusion_vs_decoder_latency_ratio``, and a profile of one call: ``profile_sampling_ms``
(farthest point sampling), ``profile_grouping_ms`` (ball queries), ``profile_mlp_ms``
(PointNet++ MLPs), ``profile_decoder_ms`` (transformer + heads), ``profile_prepare_ms``
(validation + resampling). Everything runs with the product defaults
(``model.inference_threads`` = 1 intra-op thread, reported as ``model_threads``) except
``model_call_ms_p50_default_threads``, which keeps torch's default thread count
(``torch_default_threads``; on a shared 2-core machine OpenMP threads stall each other).
The networks are untrained (latency does not depend on the weights); the scan is simulated
in the ``apartment`` world.
"""

from __future__ import annotations

from pathlib import Path
import tempfile
import time

import numpy as np
import torch

from mesh_mcl_ros.bench.timing import median_ms
from mesh_mcl_ros.config import Config
from mesh_mcl_ros.model import grouping
from mesh_mcl_ros.model.export import build_metadata, export_model
from mesh_mcl_ros.model.network import build_model, count_parameters
from mesh_mcl_ros.model.observation import ObservationModel
from mesh_mcl_ros.model.precision import autocast

#: World the benchmark scan is simulated in.
BENCH_WORLD = 'apartment'


def _scan(cfg: Config) -> np.ndarray:
    from mesh_mcl_ros.data import BuildingSource
    from mesh_mcl_ros.worlds import load_building_mesh

    scene = BuildingSource(load_building_mesh(BENCH_WORLD), cfg).build()
    rng = np.random.default_rng(0)
    return scene.simulate(scene.sample_poses(1, rng), rng)[0]


def _exported(cfg: Config, folder: Path, name: str) -> Path:
    torch.manual_seed(0)
    net = build_model(cfg.model)
    net.set_normalization(torch.tensor([9.0, 7.0, 3.0]), 10.0)
    meta = build_metadata(cfg, '0' * 64, 1000.0, [9.0, 7.0, 3.0], 10.0)
    return export_model(net, folder / name, meta)


def _profile(model: ObservationModel, scan: np.ndarray, repeats: int) -> dict:
    mc = model.config.model
    pts = model.prepare(scan)
    t_sampling = median_ms(lambda: _fps_chain(pts, mc.sa_npoints), repeats)
    fps, ball = grouping.group_cloud(pts, mc.sa_npoints, mc.sa_radii, mc.sa_nsamples)
    t_ball = median_ms(lambda: _ball_queries(pts, fps, mc), repeats)
    p = torch.from_numpy(pts)[None]
    f = [torch.from_numpy(x)[None] for x in fps]
    b = [torch.from_numpy(x)[None] for x in ball]
    enc = model.module.encoder
    dec = model.module.decoder
    with torch.inference_mode(), autocast(model.precision, model.device):
        emb = enc.forward_grouped(p, f, b)
        t_mlp = median_ms(lambda: enc.forward_grouped(p, f, b), repeats)
        t_dec = median_ms(lambda: dec(emb), repeats)
    return {
        'profile_prepare_ms': median_ms(lambda: model.prepare(scan), repeats),
        'profile_sampling_ms': t_sampling,
        'profile_grouping_ms': t_ball,
        'profile_mlp_ms': t_mlp,
        'profile_decoder_ms': t_dec,
    }


def _ball_queries(pts: np.ndarray, fps: list[np.ndarray], mc) -> None:
    """The cKDTree part of ``group_cloud`` (trees + ball queries), centroids given."""
    from scipy.spatial import cKDTree

    cur = pts
    for f, r, k in zip(fps, mc.sa_radii, mc.sa_nsamples):
        cKDTree(cur).query(cur[f], k=k, distance_upper_bound=r,
                           workers=grouping.KDTREE_WORKERS)
        cur = cur[f]


def _fps_chain(pts: np.ndarray, npoints: list[int]) -> None:
    cur = pts
    for n in npoints:
        cur = cur[grouping.fps_numpy(cur, n)]


def run(quick: bool) -> dict:
    repeats = 5 if quick else 30
    cfg = Config()
    scan = _scan(cfg)
    plain = Config()
    plain.model.confidence = False
    diff = Config()
    diff.model.head = 'diffusion'
    out: dict = {
        'model_params': count_parameters(build_model(cfg.model)),
        'model_params_plain': count_parameters(build_model(plain.model)),
    }
    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        dec_path = _exported(cfg, folder, 'decoder.pt')
        diff_path = _exported(diff, folder, 'diffusion.pt')
        try:
            # torch's default thread count first ...
            many = ObservationModel.load(dec_path, threads=0)
            out['torch_default_threads'] = threads
            out['model_call_ms_p50_default_threads'] = median_ms(lambda: many.predict(scan),
                                                                 repeats, warmup=3)
            # ... then the product defaults (model.inference_threads, _precision).
            t0 = time.perf_counter()
            model = ObservationModel.load(dec_path)
            out['model_load_s'] = time.perf_counter() - t0
            out['model_precision'] = model.precision
            out['model_threads'] = torch.get_num_threads()
            dec_ms = median_ms(lambda: model.predict(scan), repeats, warmup=3)
            out['model_call_ms_p50'] = dec_ms
            fp32 = ObservationModel.load(dec_path, precision='fp32')
            out['model_call_ms_p50_fp32'] = median_ms(lambda: fp32.predict(scan), repeats,
                                                      warmup=3)
            diffusion = ObservationModel.load(diff_path)
            diff_ms = median_ms(lambda: diffusion.predict(scan), repeats, warmup=3)
            out['diffusion_call_ms_p50'] = diff_ms
            out['diffusion_vs_decoder_latency_ratio'] = diff_ms / dec_ms
            out.update(_profile(model, scan, repeats))
        finally:
            torch.set_num_threads(threads)
    return out
