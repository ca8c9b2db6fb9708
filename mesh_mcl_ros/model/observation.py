"""The learned observation model at run time: an exported model file -> MoG per scan.

:class:`ObservationModel` loads the TorchScript file written by
:func:`mesh_mcl_ros.model.export.export_model`, checks it against the mesh in use, and maps a
sensor-frame scan to a :class:`~mesh_mcl_ros.model.mog.MoG` in the map frame. It computes the
grouping indices with the fast compiled path (:func:`~mesh_mcl_ros.model.grouping.group_cloud`)
and calls the scripted ``forward_grouped``; the file's own ``forward`` (pure-torch grouping)
is what a user without this package would call.

Input policy of :meth:`ObservationModel.predict` (the same as training preprocessing):

* ``points`` must be an ``(N, 3)`` array (else :class:`InputError`);
* rows containing NaN are dropped (NaN is the usual "no return" marker); any remaining
  non-finite value (+-inf) is an error, as is a cloud with no row left;
* the range cut of the model's ``preprocess`` config is applied (idempotent on preprocessed
  scans; a scan with nothing in range is an :class:`InputError`);
* more than ``model.num_points`` points: a random subset without replacement; fewer: every
  point once plus random duplicates; the order is random (the FPS start is then random, as in
  training).

Heading-canonical models (``metadata['heading']['mode']`` walls / uniform, issue 9): every
prepared scan gets its candidate yaws (:func:`~mesh_mcl_ros.model.heading.heading_candidates`
against the training mesh's wall histogram stored in the file), all rotated copies of all
scans run through the network in one batch sharing their grouping indices, and the
candidates are combined into one MoG whose components carry a yaw
(:mod:`mesh_mcl_ros.model.candidates`); given the map (``mesh_map``), the candidates are
re-weighted by how well the scan fits the mesh at their poses (:mod:`mesh_mcl_ros.model.verify`,
``heading.verify``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from mesh_mcl_ros.config import Config
from mesh_mcl_ros.errors import InputError, ModelFileError
from mesh_mcl_ros.model.export import load_exported
from mesh_mcl_ros.model.candidates import prune, run_candidates
from mesh_mcl_ros.model.grouping import group_cloud
from mesh_mcl_ros.model.heading import heading_candidates
from mesh_mcl_ros.model.mog import MoG
from mesh_mcl_ros.model.network import FAR_FROM_ORIGIN_M
from mesh_mcl_ros.model.precision import autocast, resolve_precision
from mesh_mcl_ros.model.verify import verify

#: Scans per forward call in :meth:`ObservationModel.predict_batch`.
PREDICT_CHUNK = 16
#: Forward passes run by :meth:`ObservationModel.warm_up` (TorchScript profiles the first
#: calls and oneDNN builds its kernels: the first two calls take up to 1-3 s on a CPU).
WARMUP_CALLS = 2
#: Radius of the synthetic spherical scan used for the warm-up, metres.
WARMUP_RADIUS_M = 5.0


class ObservationModel:
    """An exported observation model (decoder, confidence decoder or diffusion head).

    Args:
        module: the loaded TorchScript module.
        metadata: its metadata (``export.build_metadata``).
        precision: ``auto``, ``bf16`` or ``fp32``; ``None`` takes
            ``model.inference_precision`` from the file's config.
        device: torch device for the network.
        seed: seed of the input resampling (and of the diffusion sampler's noise).
        threads: intra-op threads to set for the process (``torch.set_num_threads``) when
            > 0; ``None`` takes ``model.inference_threads`` from the file's config; 0 leaves
            torch's setting.
    """

    def __init__(self, module: torch.jit.ScriptModule, metadata: dict,
                 precision: str | None = None, device: str | torch.device = 'cpu',
                 seed: int = 0, threads: int | None = None, mesh_map=None) -> None:
        self.module = module.eval()
        #: The map (``mesh.MeshMap``) for the verification of heading candidates; None: off.
        self.mesh_map = mesh_map
        self.metadata = metadata
        try:
            self.config = Config.from_dict(metadata['config'])
        except Exception as exc:
            raise ModelFileError(f'the config inside the model file cannot be read ({exc}); '
                                 're-export it with this version of mesh-mcl') from None
        self.device = torch.device(device)
        self.precision = resolve_precision(precision or self.config.model.inference_precision,
                                           self.device)
        threads = self.config.model.inference_threads if threads is None else threads
        if threads > 0 and torch.get_num_threads() != threads:
            torch.set_num_threads(int(threads))  # process-wide (4 ms to change: not per call)
        self.rng = np.random.default_rng(seed)
        self._seed = int(seed)
        self._calls = 0

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path, mesh_fingerprint: str | None = None,
             precision: str | None = None, device: str | torch.device = 'cpu',
             seed: int = 0, warmup: bool = True,
             threads: int | None = None, mesh_map=None) -> ObservationModel:
        """Load an exported model file.

        Args:
            path: the ``.pt`` file.
            mesh_fingerprint: the fingerprint of the mesh in use (``MeshMap.fingerprint``), or
                the fingerprints it accepts (``MeshMap.fingerprints``: also the legacy
                order-dependent one of older models); when given, a model trained on another
                mesh is refused.
            precision, device, seed, threads: see the class.
            warmup: run :meth:`warm_up` so that the first real call is fast.
            mesh_map: the map (``mesh.MeshMap``) the heading candidates are verified against
                (heading-canonical models with ``heading.verify``); its fingerprint is
                checked like ``mesh_fingerprint``.

        Raises:
            ModelFileError: not such a model file, or trained for another mesh.
        """
        module, meta = load_exported(path, device)
        trained = meta.get('mesh_fingerprint', '')
        if mesh_map is not None and mesh_fingerprint is None:
            mesh_fingerprint = mesh_map.fingerprint
        if mesh_map is not None and mesh_fingerprint == mesh_map.fingerprint:
            mesh_fingerprint = mesh_map.fingerprints
        accepted = {mesh_fingerprint} if isinstance(mesh_fingerprint, str) else \
            set(mesh_fingerprint or ())
        if mesh_fingerprint is not None and trained not in accepted:
            mesh_fingerprint = sorted(accepted)[0] if not isinstance(mesh_fingerprint, str) \
                else mesh_fingerprint
            raise ModelFileError(
                f'{path} was trained for mesh {trained[:16]}..., but the mesh in use is '
                f'{mesh_fingerprint[:16]}...; train a model on this mesh ("mesh-mcl train '
                '--mesh ...") or load the mesh the model was trained on (for an IFC file also '
                'with the mesh.* settings of its training: ifc_exclude, ifc_doors, '
                'ifc_orient)')
        center = (meta.get('normalization') or {}).get('center')
        far = 0.0 if center is None else float(np.abs(np.asarray(center, float)).max())
        if far > FAR_FROM_ORIGIN_M:
            logging.getLogger(__name__).warning(
                '%s was trained on a mesh %.0f m from the origin: its positions are float32, '
                '%.2f m apart there; shift the mesh near the origin and retrain', path, far,
                float(np.spacing(np.float32(far))))
        model = cls(module, meta, precision=precision, device=device, seed=seed,
                    threads=threads, mesh_map=mesh_map)
        if warmup:
            model.warm_up()
        return model

    def warm_up(self) -> None:
        """Run :data:`WARMUP_CALLS` forward passes on a synthetic spherical scan (leaves the
        resampling RNG and the diffusion seeds untouched)."""
        n = self.config.model.num_points
        d = np.random.default_rng(0).normal(size=(n, 3))
        cloud = (WARMUP_RADIUS_M * d / np.linalg.norm(d, axis=1, keepdims=True))
        for _ in range(WARMUP_CALLS):
            self._forward(cloud.astype(np.float32)[None])
        self._calls = 0

    # ------------------------------------------------------------------ metadata
    @property
    def mesh_fingerprint(self) -> str:
        return str(self.metadata['mesh_fingerprint'])

    @property
    def volume_m3(self) -> float:
        """Navigable volume V of the training mesh, m^3."""
        return float(self.metadata['volume_m3'])

    @property
    def head(self) -> str:
        return str(self.metadata['head'])

    @property
    def num_hypotheses(self) -> int:
        return int(self.metadata['num_hypotheses'])

    @property
    def has_confidence(self) -> bool:
        return bool(self.metadata['confidence'])

    @property
    def heading_mode(self) -> str:
        """``off`` (sensor-frame model, the paper), ``walls`` or ``uniform``."""
        return str((self.metadata.get('heading') or {}).get('mode', 'off'))

    @property
    def wall_histogram(self) -> np.ndarray | None:
        """The training mesh's wall-direction histogram (heading-canonical models)."""
        h = (self.metadata.get('heading') or {}).get('wall_histogram')
        return None if h is None else np.asarray(h, dtype=np.float64)

    def candidate_yaws(self, prepared: np.ndarray) -> np.ndarray:
        """Candidate sensor yaws (radians) of a prepared scan."""
        return heading_candidates(prepared, self.wall_histogram, self.config.heading)

    # ------------------------------------------------------------------ inference
    def prepare(self, points: np.ndarray) -> np.ndarray:
        """Validate and resample one scan (module docstring) -> ``(num_points, 3)`` float32."""
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f'a scan must be an (N, 3) array of x, y, z in the sensor frame; '
                             f'got shape {pts.shape}')
        if not np.issubdtype(pts.dtype, np.number):
            raise InputError(f'a scan must be numeric; got dtype {pts.dtype}')
        pts = pts.astype(np.float32, copy=False)
        pts = pts[~np.isnan(pts).any(axis=1)]
        if len(pts) == 0:
            raise InputError('the scan is empty (or every point is NaN); pass the points of a '
                             'LiDAR scan in the sensor frame')
        if not np.isfinite(pts).all():
            raise InputError('the scan contains infinite coordinates; drop or NaN them first')
        pre = self.config.preprocess
        r = np.linalg.norm(pts, axis=1)
        pts = pts[(r >= pre.min_range_m) & (r <= pre.max_range_m)]
        if len(pts) == 0:
            raise InputError(f'no point of the scan lies within {pre.min_range_m}-'
                             f'{pre.max_range_m} m; check it is in metres in the sensor frame')
        n = self.config.model.num_points
        if len(pts) >= n:
            idx = self.rng.choice(len(pts), size=n, replace=False)
        else:
            extra = self.rng.choice(len(pts), size=n - len(pts), replace=True)
            idx = self.rng.permutation(np.concatenate([np.arange(len(pts)), extra]))
        return np.ascontiguousarray(pts[idx])

    def predict(self, points: np.ndarray, yaws: np.ndarray | None = None) -> MoG:
        """MoG over the sensor position (map frame) for one scan ``(N, 3)`` float32 (sensor
        frame, metres).

        ``yaws``: heading-canonical models only -- candidate sensor yaws (radians, map frame)
        to use instead of the heading search, e.g. a known heading from a compass or a
        previous fix (one yaw: the heading is known).

        Raises:
            InputError: see the module docstring.
        """
        return self.predict_batch([points], None if yaws is None else [yaws])[0]

    def predict_batch(self, clouds: Sequence[np.ndarray] | np.ndarray,
                      yaws: Sequence[np.ndarray] | None = None) -> list[MoG]:
        """:meth:`predict` for many scans (a sequence of ``(N_i, 3)`` or a ``(B, N, 3)``
        array), batched through the network (``yaws``: one candidate array per scan)."""
        prepared = [self.prepare(c) for c in clouds]
        if yaws is not None and len(yaws) != len(prepared):
            raise InputError(f'yaws needs one array per scan: {len(yaws)} for '
                             f'{len(prepared)} scans')
        out: list[MoG] = []
        for i in range(0, len(prepared), PREDICT_CHUNK):
            part = None if yaws is None else [np.atleast_1d(np.asarray(y, float))
                                              for y in yaws[i:i + PREDICT_CHUNK]]
            out.extend(self._forward(np.stack(prepared[i:i + PREDICT_CHUNK]), part))
        return out

    def _forward(self, batch: np.ndarray, yaws: list | None = None) -> list[MoG]:
        """``(B, num_points, 3)`` prepared scans -> MoGs."""
        mc = self.config.model
        groups = [group_cloud(p, mc.sa_npoints, mc.sa_radii, mc.sa_nsamples) for p in batch]
        if self.heading_mode != 'off':
            return self._forward_candidates(batch, groups, yaws)
        levels = range(len(mc.sa_npoints))
        fps = [torch.from_numpy(np.stack([g[0][lv] for g in groups])).to(self.device)
               for lv in levels]
        ball = [torch.from_numpy(np.stack([g[1][lv] for g in groups])).to(self.device)
                for lv in levels]
        pts = torch.from_numpy(batch).to(self.device)
        self._calls += 1
        # The diffusion sampler draws torch noise: a private, seeded stream per call keeps
        # results reproducible without touching the caller's global RNG.
        with torch.random.fork_rng(devices=[], enabled=self.head == 'diffusion'), \
                torch.inference_mode():
            if self.head == 'diffusion':
                torch.manual_seed(self._seed * 1_000_003 + self._calls)
            with autocast(self.precision, self.device):
                emb = self.module.embed_grouped(pts, fps, ball)
            # The decoder / sampler is small: float32 is faster than autocast's casts.
            means, sigmas, weights, beta = self.module.head_outputs(emb.float())
        means, sigmas, weights, beta = (t.float().cpu().numpy()
                                        for t in (means, sigmas, weights, beta))
        return [MoG(means[b], sigmas[b], weights[b], float(np.clip(beta[b], 0.0, 1.0)))
                for b in range(len(batch))]

    def _forward_candidates(self, batch: np.ndarray, groups: list,
                            yaws: list | None = None) -> list[MoG]:
        """The heading-canonical path (module docstring)."""
        if yaws is None:
            yaws = [self.candidate_yaws(p) for p in batch]
        self._calls += 1

        def embed(pts, fps, ball):
            with autocast(self.precision, self.device):
                return self.module.embed_grouped(pts, fps, ball)

        hc = self.config.heading
        with torch.random.fork_rng(devices=[], enabled=self.head == 'diffusion'), \
                torch.inference_mode():
            if self.head == 'diffusion':
                torch.manual_seed(self._seed * 1_000_003 + self._calls)
            mogs = run_candidates(embed, lambda e: self.module.head_outputs(e.float()),
                                  list(batch), groups, yaws, float(np.radians(hc.yaw_sigma_deg)),
                                  self.has_confidence, self.device)
        if self.mesh_map is not None and hc.verify:
            mogs = [verify(m, p, self.mesh_map, hc) for m, p in zip(mogs, batch)]
        return [prune(m, hc.keep_beta_ratio) for m in mogs]
