"""One configuration schema for the CLI, the trainer, the evaluation and the ROS node.

Every section is a dataclass; :class:`Config` holds one of each. A value is addressed by a dotted
name (``filter.num_particles``), which is also the ROS parameter name. The resolved config is
saved next to every result and inside every exported model (:func:`Config.to_dict`).

Where the paper is silent, the default chosen here says so in its comment ("paper: silent").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
import typing
from typing import Any

import yaml

from mesh_mcl_ros.errors import ConfigError

#: Bumped whenever a field is renamed or its meaning changes; stored in exported models.
SCHEMA_VERSION = 1
#: The models shipped with the package: ``assets/<world>.pt`` (the demo's, the benchmarks').
ASSETS_DIR = Path(__file__).resolve().parent / 'assets'


@dataclass
class SensorConfig:
    """The LiDAR scan pattern (``mesh_mcl_ros.lidar.patterns``)."""

    #: ``hesai_xt32`` (Hilti 2022 / Aesch, GrandTour), ``velodyne_vlp16``, ``ouster_os0_128``,
    #: ``livox_mid360`` (non-repetitive, approximated: ``lidar.patterns``) or ``custom``.
    pattern: str = 'hesai_xt32'
    #: Custom pattern only: beam elevations in degrees.
    custom_elevations_deg: list[float] = field(default_factory=lambda: [-15.0, 0.0, 15.0])
    #: Custom pattern only: azimuth columns per revolution.
    custom_azimuth_steps: int = 1024
    #: Ray directions per simulated scan are subsampled to this many columns for training speed
    #: (0 keeps the sensor's full horizontal resolution). Paper: silent.
    sim_azimuth_steps: int = 360
    #: Ouster OS0-128 only: columns per revolution (512, 1024 or 2048 at 10 Hz).
    ouster_columns: int = 1024
    #: Custom pattern only: revolutions per second.
    custom_rate_hz: float = 10.0


@dataclass
class NoiseConfig:
    """Noise added to simulated scans (paper: "noise to both the ray directions and the measured
    distances"; magnitudes are silent, these are chosen near the XT32 data sheet)."""

    #: Std-dev of the angular perturbation of every ray direction, degrees.
    direction_sigma_deg: float = 0.15
    #: Std-dev of the additive range noise, metres (XT32: +-1 cm typical, +-3 cm worst).
    range_sigma_m: float = 0.02
    #: Probability that a ray returns nothing (dark / specular surfaces).
    dropout_prob: float = 0.05


@dataclass
class PreprocessConfig:
    """Preprocessing of every scan, simulated or real (paper: 0.5-20 m, 4096 points)."""

    min_range_m: float = 0.5
    max_range_m: float = 20.0
    #: Random downsample to exactly this many points; fewer are resampled with replacement.
    #: 2048 in the CPU recipe (issue 9); the paper uses 4096 (config/paper.yaml).
    num_points: int = 2048


@dataclass
class MeshConfig:
    """Reading building models (mesh_mcl_ros.mesh.loading, mesh_mcl_ros.mesh.ifc)."""

    #: Mesh files (PLY, OBJ, STL, GLB, OFF): the file's length unit in metres (0.001 mm,
    #: 0.01 cm, 0.3048 ft). IFC files are converted from their declared unit: leave 1.
    scale: float = 1.0
    #: Mesh files: the up axis, "auto" (glTF/GLB y up as their specification says, every other
    #: format z up), "z" or "y" (turned +90 deg about x onto z up). IFC: z up, leave auto.
    up_axis: str = 'auto'

    #: IFC classes left out of the map (subclasses included), each for a reason:
    #: IfcSpace (room volumes, not surfaces), IfcOpeningElement (the voids cut for doors and
    #: windows), IfcFurnishingElement / IfcFurniture / IfcSystemFurnitureElement (absent on a
    #: construction site, moved in an occupied building), IfcSite (terrain solids are not cut by
    #: basements: a basement would lie inside the ground), IfcAnnotation / IfcVirtualElement
    #: (drawing aids and virtual boundaries, nothing a LiDAR sees).
    ifc_exclude: list[str] = field(default_factory=lambda: [
        'IfcSpace', 'IfcOpeningElement', 'IfcFurnishingElement', 'IfcFurniture',
        'IfcSystemFurnitureElement', 'IfcSite', 'IfcAnnotation', 'IfcVirtualElement'])
    #: Classes loaded as the door layer: held out of the map when ifc_doors is "open".
    ifc_door_classes: list[str] = field(default_factory=lambda: ['IfcDoor'])
    #: "open": the map has door openings (walks pass; the leaves are kept aside for the
    #: as-built variants and the training copies, which close some); "closed": the leaves are
    #: in the map as the file has them (IFC exports draw every door closed).
    ifc_doors: str = 'open'
    #: Classes of the window layer, and whether it is "in_map" (frames and glazing, what a
    #: scan of a facade shows) or "left_out" (for scanners that see through glass).
    ifc_window_classes: list[str] = field(default_factory=lambda: ['IfcWindow'])
    ifc_windows: str = 'in_map'
    #: Turn every element's solid outward before merging (IFC exports may carry inverted
    #: elements; the floor rule with floors.check_normals reads face normals).
    ifc_orient: bool = True


@dataclass
class FloorConfig:
    """Standable-floor extraction (paper Sec. III-A)."""

    grid_spacing_m: float = 0.1
    #: A hit is a floor point when the next intersection above it is this far away (typical
    #: ceiling heights).
    min_clearance_m: float = 2.0
    max_clearance_m: float = 10.0
    #: Walks (evaluation, demo, simulate-bag) may also use floor with this much headroom (a
    #: person is 1.8 m; built stairs often have less than 2 m under the slab edge above them,
    #: the FZK-Haus's 1.97 m). Paper: silent (its walks are recordings). Training poses keep
    #: the 2-10 m rule.
    walk_min_clearance_m: float = 1.8
    #: Also require the hit face to point up (normal z >= cos(max_slope_deg)) and the space
    #: above it to be outside every solid (mesh_mcl_ros.mesh.floors). Paper: silent; the 2-10 m
    #: rule alone accepts the slab under IFC walls and stair steps. Needs outward normals.
    check_normals: bool = True
    #: Steepest standable surface when check_normals is on (a 35 deg sloped stair passes).
    max_slope_deg: float = 60.0
    #: Storey heights (Building.floor_heights): floor z histogram bin, and the share of all
    #: floor points a storey must hold (stairs and ramps spread thinly and are left out).
    storey_bin_m: float = 0.2
    storey_min_fraction: float = 0.05
    #: Keep only floor points from which at least this many of 4 horizontal probe rays hit a
    #: surface (0: off, the paper's rule; 4 drops open ground outside, e.g. under IFC eaves).
    min_enclosing_hits: int = 0


@dataclass
class VolumeConfig:
    """Navigable volume V, the uniform fallback likelihood 1/V (paper Sec. III-C)."""

    #: A voxel is navigable when its centre lies in the free space between a floor point and
    #: the surface above it (mesh_mcl_ros.mesh.volume).
    voxel_m: float = 1.0


@dataclass
class PoseConfig:
    """Sensor poses sampled above floor points (paper Sec. III-A)."""

    #: LiDAR mounting height above the floor, metres (paper: silent; ANYmal's XT32 sits at
    #: about 0.6-0.7 m; handheld rigs are higher, hence the wide spread).
    height_mean_m: float = 0.7
    height_sigma_m: float = 0.15
    height_min_m: float = 0.3
    height_max_m: float = 1.8
    #: Small random roll / pitch, degrees (std-dev); yaw is uniform.
    roll_pitch_sigma_deg: float = 3.0
    #: The sensor stays at least this far below the surface above its floor point, metres.
    ceiling_margin_m: float = 0.1


@dataclass
class ModelConfig:
    """PointNet++ encoder + transformer MoG decoder (paper Sec. III-B, III-C).

    The defaults are the CPU recipe of issue 9 (1.73 M parameters: 2048 points, centroids
    512 / 128 / 32, 16 neighbours per ball, 2 decoder layers), trained in about an hour on two
    CPU cores; ``config/paper.yaml`` restores the paper's network (2048 / 512 / 64 centroids of
    4096 points, 4 layers, 3.05 M parameters).
    """

    #: ``decoder`` (the paper's transformer decoder) or ``diffusion`` (Krummenacher et al.).
    head: str = 'decoder'
    #: Adds the confidence head beta and trains with the confidence NLL.
    confidence: bool = True
    num_points: int = 2048
    #: Set abstraction: centroids, radius (m), neighbours per ball, MLP widths (paper gives the
    #: centroids, radii and output widths; nsample and the inner widths are silent). Balls
    #: take the nsample nearest points within the radius; SA1 uses 8 (halves the cost of the
    #: largest layer: 1.4 s vs 2.3 s per CPU training step of 16) in the paper configuration.
    sa_npoints: list[int] = field(default_factory=lambda: [512, 128, 32])
    sa_radii: list[float] = field(default_factory=lambda: [0.5, 1.0, 2.0])
    sa_nsamples: list[int] = field(default_factory=lambda: [16, 16, 16])
    sa_mlps: list[list[int]] = field(
        default_factory=lambda: [[32, 64, 128], [128, 128, 256], [256, 256, 256]])
    global_mlp: list[int] = field(default_factory=lambda: [256, 256])
    d_model: int = 256
    num_heads: int = 4
    num_layers: int = 2
    #: Feed-forward width of the decoder layers (paper: silent; 256 gives 3.05 M parameters
    #: for the plain model, the paper reports 2.9 M; 1024 would give 4.6 M).
    dim_feedforward: int = 256
    dropout: float = 0.1
    num_hypotheses: int = 5
    #: Output heads of the K hypotheses: ``shared`` -- one linear head for mean, sigmas and
    #: weight logit that every hypothesis query goes through (the models trained up to issue
    #: 13); ``separate`` -- one head per hypothesis, as a classic mixture density network's
    #: output layer (paper: "linear prediction heads on the final decoder layer"). With
    #: ``shared`` the decoder's single memory token washed the queries out (the spread of the
    #: five query features fell from 16 to 1.4 through the two layers) and every model trained
    #: here predicted five coinciding components -- on the stairwell one broad component
    #: between the storeys (sigma_z 2.3 m). Separate heads keep K distinct means from the same
    #: features, but on the stairwell that did not help the filter (MCL Continuous Recall@1 m
    #: 0.06 vs 0.16; docs/training/stairwell_separate), so the default stays ``shared``.
    hypothesis_heads: str = 'shared'
    #: Lower bound added to the softplus of the sigma heads, metres (normalised units x scale).
    sigma_min_m: float = 0.05
    #: Diffusion head only: denoising steps.
    diffusion_steps: int = 50
    #: Group-all layer input: SA3 centroid coordinates (sensor frame) divided by this, metres
    #: (paper: silent; half the 20 m range cut).
    global_xyz_scale_m: float = 10.0
    #: Diffusion head only: denoiser MLP width and depth (paper: silent).
    diffusion_hidden: int = 256
    diffusion_layers: int = 4
    #: Diffusion head only: samples per scan and their sigma in the output MoG (paper
    #: "Baseline": 5 hypotheses, sigma 0.5 m, uniform weights).
    diffusion_samples: int = 5
    diffusion_sigma_m: float = 0.5
    #: Inference precision of ObservationModel: ``auto`` (bf16 autocast on CPUs with
    #: AMX/AVX512-BF16 and on bf16-capable GPUs, fp32 otherwise), ``bf16`` or ``fp32``.
    inference_precision: str = 'auto'
    #: Intra-op threads ObservationModel.load sets for the process (torch.set_num_threads)
    #: when > 0; 0 leaves torch's setting. 1 by default: on the shared 2-core build machines
    #: two OpenMP threads stall each other (912 ms vs 37 ms per call measured under load),
    #: and one thread keeps a call well under the ~1 s update period.
    inference_threads: int = 1


@dataclass
class HeadingConfig:
    """Heading-canonical observation model (issue 9; beyond the paper, ``model.heading``).

    ``mode``: ``walls`` (default) -- the network sees scans rotated into the map's yaw and the
    yaw is searched at run time from the scan's wall directions against the mesh's
    (``mesh_mcl_ros.model.heading``); ``uniform`` -- the same network, candidates at
    ``num_uniform`` fixed yaws only (buildings without dominant walls; train it with
    ``train_jitter_deg`` = 180 / num_uniform); ``off`` -- the paper: sensor-frame scans at any
    heading, the network learns the invariance.
    """

    mode: str = 'walls'
    #: Candidate search: correlation peaks above this share of the highest ...
    peak_ratio: float = 0.5
    #: ... at most this many candidate yaws (two per peak; 0: twice the number of the
    #: building's own wall symmetries, i.e. 4 for a Manhattan building, 6 for a hexagonal
    #: hall, at most 12) ...
    max_candidates: int = 0
    #: ... and this many evenly spaced yaws when a scan shows fewer than ``min_wall_points``
    #: wall normals (and always in mode ``uniform``).
    num_uniform: int = 8
    min_wall_points: int = 50
    #: Wall normals are estimated on this many of the scan's points (0: all). 768 of 2048
    #: gave the same accuracy on as-built apartment scans with the evaluation noise (median
    #: 0.53 deg, 90th percentile 1.1 deg, none off by more than 5 deg) in half the time.
    normal_points: int = 768
    #: Training: the canonical scan is rotated by the true yaw plus U(-j, j), j in degrees (the
    #: wall-based estimate is off by 0.5 deg median, 1.0 deg at the 90th percentile on
    #: as-built apartment scans with the evaluation noise model).
    train_jitter_deg: float = 3.0
    #: Training: this share of every batch (after the confidence warm-up) is rotated to a
    #: wrong heading, and the confidence head is trained to say beta = 0 for it
    #: (-log(1 - beta)); half of them at k x 90 deg, half at a uniform wrong yaw.
    negative_fraction: float = 0.25
    #: Candidates whose weight (the gate beta, re-scored by the map verification when on)
    #: is below this share of the best candidate's are dropped from the combined MoG (their
    #: MoG was never trained to mean anything; a narrow one would otherwise win the MAP
    #: estimate for a 1e-3 weight). 0 keeps every candidate.
    keep_beta_ratio: float = 0.25
    #: Map verification of the candidates (``model.verify``; needs the mesh at run time,
    #: which the node, evaluation and demo have): soft inlier distance tau, metres, points
    #: scored per hypothesis, and the temperature of the candidate re-weighting
    #: exp((s - s_max) / T) (scores are mean beam likelihoods in [0, 1]). ``verify`` off: the
    #: gate alone picks (read from the run's config by the node, evaluation and demo: e.g.
    #: ``mesh-mcl evaluate ... --set heading.verify=false``).
    verify: bool = True
    verify_tau_m: float = 0.3
    verify_points: int = 256
    verify_temperature: float = 0.05
    #: Re-weight only when the best candidate scores at least this (a fitting pose).
    verify_min_score: float = 0.5
    #: Translation-only alignment steps before scoring, and the largest point-to-surface
    #: distance they use, metres.
    verify_shift_steps: int = 3
    verify_max_shift_m: float = 1.0
    #: Verify every component (not only each candidate's best) and move the ones that fit
    #: the map to their aligned position (``model.verify.verify``). Off by default: on the
    #: no-clutter apartment model it changed place recognition Recall@1 m by +0.01 and MCL
    #: Continuous by -0.01 for 9.5 of the call's 40.4 ms (all 20 components scored).
    refine: bool = False
    #: Filter: std-dev of the heading kernel that weighs a particle by the candidate nearest
    #: its own yaw, degrees (0 ignores the particle's heading: positions only, as the paper).
    yaw_sigma_deg: float = 10.0


@dataclass
class TrainConfig:
    """Trainer. Defaults: the CPU recipe of issue 9 (AdamW lr 1e-3, cosine, 20 x 500 steps of
    16 cached scans, about an hour on two quiet CPU cores); ``config/paper.yaml``: the paper's
    (Adam, lr 1e-4, batch 16, 512 steps per epoch, 500 epochs, scans simulated on the fly)."""

    lr: float = 1e-3
    batch_size: int = 16
    steps_per_epoch: int = 500
    epochs: int = 20
    seed: int = 0
    #: DataLoader worker processes simulating scans.
    num_workers: int = 1
    #: Fixed, seeded validation poses for Recall@2/1 m after each epoch.
    val_size: int = 256
    #: ``auto`` (bf16 autocast on CPUs with AMX/AVX512-BF16 and on bf16-capable GPUs, fp32
    #: otherwise), ``bf16``, ``fp32``.
    precision: str = 'auto'
    #: Gradient-norm clip (0 disables).
    grad_clip: float = 1.0
    #: Intra-op threads of the training process (0: one per CPU core not used by a data
    #: worker).
    torch_threads: int = 0
    #: Write a checkpoint every this many epochs (the last epoch always).
    checkpoint_every: int = 1
    #: Confidence models train with the plain MoG NLL for at least this many steps and until
    #: its running mean beats the uniform log V, then with the confidence NLL (paper: silent;
    #: without it the gate closes before the MoG learns; 0 disables the warm-up).
    confidence_warmup_steps: int = 500
    #: > 0: simulate this many scans once (a ``scan_cache.npz`` in the output folder, reused on
    #: ``--resume``) and show them again and again with a fresh rotation about z -- the
    #: grouping indices do not change under it, so a step costs only the network (the CPU
    #: recipe, issue 9). 0: simulate every batch on the fly in the data workers (the paper).
    cache_size: int = 30000
    #: Cached data only: every cached scan is simulated with the noise sigmas multiplied by
    #: U(1, noise_scale_max) and the dropout probability drawn from U(dropout, dropout_max)
    #: (domain randomisation; 1 and 0 switch it off).
    noise_scale_max: float = 2.5
    dropout_max: float = 0.2
    #: Cached data only: this many cluttered copies of the map (pallets, crates, boxes,
    #: scaffolds, people, added partition panels; alternately light and heavy density; the
    #: map itself never changes), and the share of the cache simulated in one of them
    #: (0 and 0 switch it off). Without it the apartment model's Recall@1 m fell from 0.50 on
    #: map scans to 0.13 in the light as-built building; 4 clutter-only copies on half the
    #: cache gave MCL Continuous Recall@1 m 0.41, 8 copies with layout edits on 60 % 0.92.
    clutter_variants: int = 8
    clutter_fraction: float = 0.6
    #: Cached data only: when the mesh carries a layout (the benchmark worlds; meshes without
    #: one get clutter only), the cluttered copies also remove partitions and close doors
    #: drawn at random as the as-built levels do (seeds never the evaluation's) -- a building
    #: that differs from its map the way real sites do, not the evaluation's own edits. With
    #: it (and 8 copies, 30,000 scans, 10,000 steps) the apartment model's light as-built
    #: place recognition Recall@1 m rose from 0.24 to 0.48 (issue 9 note).
    layout_edits: bool = True
    #: Learning-rate schedule: ``constant`` (paper) or ``cosine`` (to lr_min_factor x lr at the
    #: last step, after ``warmup_steps`` of linear warm-up).
    schedule: str = 'cosine'
    lr_min_factor: float = 0.05
    warmup_steps: int = 200
    #: AdamW decoupled weight decay (0: Adam, the paper).
    weight_decay: float = 0.01
    #: Confidence models: ``joint`` -- Eq. 3 trains MoG and gate together (the paper);
    #: ``detached`` -- Eq. 2 trains the MoG, Eq. 3 on the detached MoG density the gate
    #: (``DecoderNetwork.loss_grouped``: with wrong-heading negatives, ``joint`` closed the
    #: gate for good on the apartment).
    gate_loss: str = 'detached'
    #: Decoder models: weight of the winner-takes-all term ``-max_k log N_k(r_gt)`` added to
    #: Eq. 2 / 3 (``model.losses.best_component_nll``; 0 switches it off, the paper). Tried
    #: against the coinciding hypotheses (issue 13 note): 0.5 on the stairwell with the shared
    #: heads left validation worse at every epoch up to 8 (mean error 7.0 vs 4.5 m) and the
    #: five components still coincided. Kept for experiments, off by default.
    wta_weight: float = 0.0
    #: Building-size rule (paper: Aesch, its largest building, trained 1,000 epochs against
    #: 400-500 for the others): ``epochs`` and ``cache_size`` are the recipe for a building
    #: of up to ``volume_reference_m3`` navigable volume (the hall, 1,168, and the apartment,
    #: 1,233 m^3, where the CPU recipe was set); a larger one gets both multiplied by
    #: ``min(V / volume_reference_m3, volume_scale_max)`` -- as many steps and scans per
    #: cubic metre, up to the cap (``train.volume_scale``; 1 or a reference of 0 switch it
    #: off). Without it the site (9,102 m^3) ended at validation Recall@1 m 0.08, still
    #: rising; the cap of 2 is the paper's Aesch ratio and keeps the site at about two
    #: hours on two cores.
    volume_reference_m3: float = 1250.0
    volume_scale_max: float = 2.0


@dataclass
class MotionConfig:
    """Motion-model noise (paper: zero-mean Gaussian whose sigma "is derived from the change in
    pose ... together with the elapsed time"; the law is silent). Chosen law, per axis:
    sigma_t = trans_per_m * |dt| + trans_per_s * dt_s, sigma_r = rot_per_rad * |dr| +
    rot_per_s * dt_s, with sigma_z = z_factor * sigma_t."""

    trans_per_m: float = 0.1
    trans_per_s: float = 0.05
    rot_per_rad: float = 0.1
    rot_per_s: float = 0.02
    z_factor: float = 0.3
    #: Roll / pitch noise sigma = rp_factor * sigma_r (yaw gets sigma_r): a legged-inertial
    #: estimator observes gravity, so tilt drifts far less than heading. Paper: silent.
    rp_factor: float = 0.2


@dataclass
class FilterConfig:
    """Monte Carlo localization (paper Sec. III-E)."""

    num_particles: int = 1000
    #: kappa_sim-to-real; the confidence model uses kappa = kappa_s2r * beta.
    kappa_s2r: float = 0.5
    use_confidence: bool = True
    #: Positions of this many random particles are replaced by the MoG means after resampling.
    inject_k: int = 5
    #: Injected particles also take the yaw of their MoG component when the model predicts
    #: headings (heading-canonical models; beyond the paper, which injects positions only).
    inject_heading: bool = True
    dbscan_eps_m: float = 1.0
    dbscan_min_samples: int = 100
    #: Estimate.converged: the largest cluster holds more than this share of the particles ...
    converged_min_fraction: float = 0.5
    #: ... and its horizontal spread (sqrt of the largest eigenvalue of its x-y covariance) is
    #: below this, metres. Paper: silent.
    converged_max_xy_std_m: float = 1.0
    #: ParticleFilter.set_pose without a covariance: std-devs of the particle cloud drawn
    #: around the given pose (x, y; z; yaw; roll and pitch). Paper: silent (nav2_amcl's
    #: initial_cov is 0.5 m, 0.26 rad).
    init_sigma_xy_m: float = 0.5
    init_sigma_z_m: float = 0.1
    init_sigma_yaw_deg: float = 15.0
    init_sigma_roll_pitch_deg: float = 2.0
    #: Map mode (``filter.map_likelihood``; beyond the paper, which weighs by the MoG alone):
    #: wherever the filter has the map mesh (node, localize-bag, demo, the evaluation's
    #: ``+map`` rows) the weights are also multiplied by a tempered beam model of the scan in
    #: the mesh (``filter.map_likelihood`` module), and the MoG becomes mainly the proposal:
    #: kappa ``map_kappa_s2r`` instead of ``kappa_s2r`` (for MoGs with headings: without
    #: them injection cannot place full poses, and kappa_s2r stays), ``map_inject_k`` poses
    #: injected, scattered around the MoG means by ``map_inject_sigma_*``. Without a
    #: mesh (and with ``false``) the filter is the paper's. Chosen on evaluation seed 2
    #: (apartment, light as-built; issue 9 note), reported on seed 1.
    map_likelihood: bool = True
    #: With the v3 model of issue 9 kappa 0 measured best (the MoG as proposal only), with
    #: the v4 model (layout-edited training copies) the paper's 0.5: seed 2 Continuous
    #: Recall@1 m 0.942 vs 0.897 (seed 1: 0.930 vs 0.815), with map_weight 0.05.
    map_kappa_s2r: float = 0.5
    map_inject_k: int = 100
    #: Map mode: besides the ``map_inject_k`` poses, this share as many more are injected,
    #: each on another storey of its vertical line, the same height above that floor
    #: (``filter.storeys``; beyond the paper: on self-similar floors the model's storey is
    #: hardly better than chance, its x, y much better, and the map tells the storeys apart
    #: over a walk). 0 switches it off. Chosen on evaluation seed 2, same queries, three
    #: filter seeds each, map-mode Recall@1 m Continuous / Reinit: stairwell (plain
    #: decoder) 0.58 / 0.44 -> 0.68 / 0.43; apartment (shipped model) 0.90 / 0.76 -> 0.89 /
    #: 0.76. Moving half of the 100 instead of adding 50 cost the apartment Reinit 0.83 ->
    #: 0.77 in one run. 1.0 not tried.
    map_inject_storeys: float = 0.5
    #: Map mode: this share of every MoG component's weight goes to copies of it on the
    #: other storeys of its line (``StoreyHedge.widen``): the filter can then overrule a
    #: model that is sure of the wrong storey (``test/test_filter_storeys.py``), but it also
    #: discounts a model that knows it. Measured on seed 2 with 0.5 (and half the injected
    #: poses moved), one run each: stairwell Continuous 0.60 -> 0.67, Reinit 0.42 -> 0.35;
    #: apartment 0.94 -> 0.92, Reinit 0.83 -> 0.65. Off by default. With the storey test,
    #: against a stand-in MoG sure of a storey that is right half the time (stairwell,
    #: docs/studies/storey_test section 6): 0.79 / 0.88 / 0.93 at 0 / 0.25 / 0.5, while the
    #: apartment model's heavy as-built Reinit falls 0.70 -> 0.62 at 0.25 and 0.5.
    map_storey_weight: float = 0.0
    map_inject_sigma_xy_m: float = 2.5
    map_inject_sigma_yaw_deg: float = 3.0
    #: Beam model: ``map_beams`` scan beams per update; range sigma ``map_sigma_m +
    #: map_sigma_per_m * r``; ``map_hit_weight`` of the mass on the hit, the rest uniform over
    #: ``map_max_range_m`` (clutter, changed walls); log-likelihood times ``map_weight``
    #: (neighbouring beams are not independent).
    map_beams: int = 64
    map_sigma_m: float = 0.1
    map_sigma_per_m: float = 0.05
    map_hit_weight: float = 0.7
    #: Short-reading term of the beam model (Probabilistic Robotics, Sec. 6.3): this share
    #: of the mass (taken from the uniform term, ``z_rand = 1 - map_hit_weight -
    #: map_short_weight``) on readings in front of the mapped surface, falling off as
    #: ``exp(-map_short_rate_per_m * r)``: clutter and people are met near the sensor, never
    #: behind a wall (nav2_amcl's ``z_short`` / ``lambda_short``). 0 switches it off -- the
    #: default: measured with the shipped apartment model, evaluation seed 2, filter seeds
    #: 3-5, map-mode Recall@1 m Continuous / Reinit (``docs/studies/beam_focus/
    #: filter_study.py``), 0.2 at rate 0.3 gave light as-built 0.883 / 0.767 -> 0.916 /
    #: 0.778, heavy 0.769 / 0.672 -> 0.780 / 0.611 (Reinit lower on every seed): a gain
    #: where the site differs little, a loss for a fresh fix where it differs most.
    map_short_weight: float = 0.0
    map_short_rate_per_m: float = 0.3
    map_max_range_m: float = 20.0
    map_weight: float = 0.05
    #: While tracking (the last estimate converged), the map term is left out of a step when
    #: no particle explains this share of the beams by the hit term (the scan fits nowhere:
    #: an as-built change in front of the sensor; weighing by it then only scatters the
    #: particles). While searching it is always used. 0: never left out.
    map_min_inliers: float = 0.7
    #: Map mode: besides the ``map_beams`` random beams, read this many more where the
    #: cloud's modes disagree (``filter.beam_focus``; beyond the paper: two storeys of the
    #: stairwell differ in 2-3 % of the beams, so 64 random ones hardly tell them apart).
    #: The modes: up to ``map_focus_modes`` best-weighted particles ``map_focus_sep_m``
    #: apart; the candidates: ``map_focus_candidates`` other beams of the scan, cast from
    #: every mode; a beam separates two modes when their ranges differ by more than
    #: ``map_focus_min_sigmas`` x sigma(r). 0 switches it off -- the default, because it
    #: sharpens the storey where the map is right and amplifies the as-built edits where
    #: those are what sets the storeys apart (measured in docs/studies/beam_focus: apartment
    #: light 0.90 -> 0.81, none 0.93 -> 0.93; stairwell storey oracle 0.73 -> 0.85).
    #: ``map_focus_sep_m`` 2.5 (about a storey) keeps the modes of one storey together.
    map_focus_beams: int = 0
    map_focus_candidates: int = 2048
    map_focus_modes: int = 8
    map_focus_sep_m: float = 2.5
    map_focus_min_sigmas: float = 2.0
    #: Map mode: a sequential test of the tracked storey (``filter.storey_test``; beyond the
    #: paper). While the estimate has converged, ``map_storey_test_poses`` particles within
    #: ``map_storey_test_radius_m`` of it are copied onto every other storey of its vertical
    #: line and ``map_storey_test_beams`` beams of the scan scored at all of them; each other
    #: storey's log-likelihood ratio against the tracked one (the filter's tempered beam
    #: model, nat) feeds a CUSUM, and when one passes ``map_storey_test_threshold`` the
    #: tracked storey's particles move there. 0 beams switches it off (it needs the storey
    #: hedge's floors, built whenever one of map_inject_storeys, map_storey_weight and this
    #: is set). The threshold is in the tempered nat of ``map_weight``: a change of
    #: ``map_weight`` or of the beam count changes what one scan adds. Chosen on evaluation
    #: seed 2 (docs/studies/storey_test, map-mode Continuous Recall@1 m, filter seeds 3-5):
    #: stairwell storey oracle 0.77 -> 0.96 (seeds 3-7: 0.73 -> 0.96; threshold 3 / 6 / 12:
    #: 0.96 / 0.96 / 0.94);
    #: apartment, shipped model, light as-built 0.90 -> 0.90 (threshold 3: 0.88, its walks
    #: hop to the wrong storey for a few steps); site storey oracle 0.97 -> 0.93, where the
    #: light as-built's removed partitions make the open ground floor fit (as-built none:
    #: 0.92 -> 0.97). Heavy as-built (2 seeds): stairwell oracle 0.52 -> 0.77, site oracle
    #: 0.77 -> 0.87, apartment model 0.80 -> 0.76 (a model that knows its storey, overruled
    #: by a map whose edits are what sets the storeys apart: switch the test off there).
    #: Cost: ``storey_test_ms_p50`` in ``mesh-mcl bench --only filter`` (~16 ms).
    map_storey_test_beams: int = 512
    map_storey_test_poses: int = 32
    map_storey_test_radius_m: float = 1.0
    map_storey_test_threshold: float = 6.0


@dataclass
class RefineConfig:
    """Scan-to-mesh registration behind the filter (issue 11; beyond the paper): point-to-plane
    ICP of the scan against the mesh from the filter's estimate (``refine.registration``)."""

    #: Register every estimate of a converged filter (node, localize-bag, demo).
    enabled: bool = True
    #: Scan points used (a random subset; all when fewer).
    num_points: int = 1024
    #: Gauss-Newton iterations at most; stop when a step moves less than these.
    max_iterations: int = 20
    converged_m: float = 1e-3
    converged_deg: float = 0.05
    #: Correspondences farther than the threshold from the mesh are dropped. The threshold
    #: starts at ``max_correspondence_m`` and shrinks by ``threshold_decay`` per iteration,
    #: never below ``min_correspondence_m`` (convergence is tested there).
    max_correspondence_m: float = 0.5
    min_correspondence_m: float = 0.05
    threshold_decay: float = 0.6
    #: Geman-McClure kernel scale as a fraction of the threshold (KISS-ICP: 1/3).
    kernel_fraction: float = 0.33
    #: Directions of the (rotation-scaled) normal matrix with an eigenvalue below
    #: ``degenerate_ratio`` x the largest are not updated and get ``unconstrained_sigma_m`` /
    #: ``unconstrained_sigma_deg`` in the covariance (a corridor along its axis). Rotations
    #: are scaled by ``rotation_scale_m`` (metres per radian) for that test.
    degenerate_ratio: float = 1e-3
    rotation_scale_m: float = 5.0
    unconstrained_sigma_m: float = 10.0
    unconstrained_sigma_deg: float = 90.0
    #: Acceptance: at least ``min_inlier_fraction`` of the points within ``inlier_m`` of the
    #: mesh after registration, their RMS distance at most ``max_rmse_m``, the pose moved at
    #: most ``max_step_m`` / ``max_step_deg`` from the filter's estimate, converged.
    inlier_m: float = 0.1
    min_inlier_fraction: float = 0.5
    max_rmse_m: float = 0.06
    max_step_m: float = 1.0
    max_step_deg: float = 10.0
    #: Feed an accepted registration back: the particles within ``filter.dbscan_eps_m`` of
    #: the estimate move by its correction. Apartment, light as-built, evaluation seed 2
    #: (the tuning seed): MCL Continuous Recall@1 m 0.967 -> 0.977, Recall@0.1 m 0.925 ->
    #: 0.965; seed 1: 0.825 -> 0.818 and 0.753 -> 0.767.
    recenter: bool = True


@dataclass
class EvalConfig:
    """Evaluation harness (paper Sec. IV)."""

    #: Recall radii: the paper's four, then the registration's scale (issue 11).
    recall_radii_m: list[float] = field(default_factory=lambda: [4.0, 2.0, 1.0, 0.5, 0.25,
                                                                 0.1])
    #: ``localize-bag`` scores an estimate only where the ground-truth samples around its
    #: stamp are at most this far apart, seconds (sparse ground truth -- control points, a
    #: total station losing its prism -- would otherwise be interpolated along a straight
    #: line the robot did not walk). 0: no limit.
    gt_max_gap_s: float = 1.0
    reinit_every: int = 10
    #: ScanContext++ database size (paper: 1000 simulated scans).
    scancontext_db_size: int = 1000
    #: MoG for retrieval baselines: sigma (paper: 0.5 m) and top-K.
    baseline_sigma_m: float = 0.5
    #: Retrieval baselines: matches kept as MoG components (paper: top K = 5).
    baseline_top_k: int = 5
    #: ScanContext (Kim & Kim, IROS 2018 / gisbi-kim/scancontext): 20 rings x 60 sectors; max
    #: radius matched to the 20 m preprocessing range (the original's 80 m is for outdoor
    #: scans); bin value = max z + lidar height (the original's LIDAR_HEIGHT = 2 m, so that
    #: occupied bins are > 0 and empty bins are 0); ring-key KD-tree candidates (original: 10).
    scancontext_rings: int = 20
    scancontext_sectors: int = 60
    scancontext_max_radius_m: float = 20.0
    scancontext_lidar_height_m: float = 2.0
    scancontext_candidates: int = 10
    #: ScanContext's own heading -- the best column shift of each match -- goes into its MoG
    #: (the heading kernel of ``heading.yaw_sigma_deg``, one candidate per match), and under
    #: ``heading.verify`` its matches are checked against the map like the learned models'
    #: candidates (``baselines.scancontext``; beyond the paper). False: the paper's
    #: position-only baseline (the filter injects and weighs its particles at any heading).
    scancontext_heading: bool = True
    #: Random baseline: size of the pool of simulated poses it draws from.
    random_pool_size: int = 1000
    seed: int = 1
    #: Evaluation step rate, Hz (paper: "propagated with predictions at roughly 1 Hz").
    rate_hz: float = 1.0
    #: Query trajectories and evaluation steps per trajectory (paper: silent).
    num_trajectories: int = 5
    steps_per_trajectory: int = 120
    #: Variant of the map the query scans are simulated in (``worlds.as_built``).
    as_built_level: str = 'light'
    #: Odometry fed to the filter: ``noisy_gt`` (paper: ground-truth delta + zero-mean noise)
    #: or ``drift`` (``trajectories.odometry_with_drift``).
    odometry: str = 'noisy_gt'
    #: ``noisy_gt`` only: noise sigma = this factor x the motion.* law (paper: silent).
    odom_noise_scale: float = 0.5
    #: Sim-to-real gap of the query scans (paper: real scans; these are chosen): training noise
    #: sigmas are multiplied by these factors, ...
    query_range_sigma_factor: float = 2.0
    query_direction_sigma_factor: float = 1.5
    #: ... the ray dropout probability replaced by this one, ...
    query_dropout_prob: float = 0.15
    #: ... the sensor raised by this much over the planned poses (another mounting height), ...
    query_height_offset_m: float = 0.05
    #: ... and the pattern simulated at this azimuth resolution (0: the sensor's full one).
    query_azimuth_steps: int = 512
    #: Recovery experiment (paper's third claim): trials, step budget, success radius, and the
    #: spread of the particles forced onto the wrong pose (paper: silent).
    recovery_trials: int = 10
    recovery_budget_steps: int = 20
    recovery_radius_m: float = 1.0
    recovery_jitter_m: float = 0.2
    #: Fig. 5 colour scale of the place recognition error, metres (paper: 0-4 m).
    plot_error_max_m: float = 4.0
    #: Continuous-mode particle snapshots drawn per storey.
    plot_snapshots: int = 4


@dataclass
class NodeConfig:
    """ROS localizer node (``mesh_mcl_ros.ros``); names follow nav2_amcl where they exist."""

    model_file: str = ''
    mesh_file: str = ''
    global_frame_id: str = 'map'
    #: Empty: taken from the odometry message.
    odom_frame_id: str = ''
    base_frame_id: str = ''
    #: Broadcast ``global_frame_id`` -> odom on ``/tf`` after every update (and the last one
    #: again, re-stamped, at every cloud between updates), as nav2_amcl does
    #: (needs ``tf2_msgs``, i.e. a sourced ROS 2 install; without it the node says so once).
    tf_broadcast: bool = True
    #: The broadcast transform is stamped this far after the cloud, so that TF lookups up to
    #: then succeed between updates (nav2_amcl's ``transform_tolerance``), seconds.
    transform_tolerance_s: float = 1.0
    #: base -> lidar extrinsic: x y z (m) qx qy qz qw.
    lidar_extrinsic: list[float] = field(
        default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    update_min_d: float = 0.2
    update_min_a: float = 0.2
    #: Maximum filter update rate, Hz (paper: about 1 Hz).
    max_update_rate_hz: float = 1.0
    points_qos_depth: int = 5
    #: Subscribe to points reliably (only matches reliable publishers, e.g. a bag replay;
    #: drivers publish best effort, which the default sensor-data QoS matches).
    points_qos_reliable: bool = False
    odom_qos_depth: int = 50
    initialpose_qos_depth: int = 1
    #: Standing still, the filter still updates at this rate, Hz (0: only after update_min_d /
    #: update_min_a of motion or a request_nomotion_update call, as nav2_amcl does). Paper:
    #: continuous MCL at about 1 Hz.
    nomotion_update_rate_hz: float = 1.0
    #: A cloud may be this much newer than the newest odometry sample (that sample is then
    #: used); a later cloud is dropped as "no odometry", seconds. Paper: silent.
    odom_tolerance_s: float = 0.2
    #: Odometry history kept for interpolation at cloud stamps, seconds.
    odom_buffer_s: float = 10.0
    #: A cloud stamped inside a gap of more than this between two odometry samples is
    #: dropped (``dropped_odom_gap``): a bag with a lost stretch of odometry gives no pose
    #: in between, and a straight line across it would be a guess. The next cloud after the
    #: gap gets the odometry's own motion across it. Seconds; 0: no limit. Paper: silent.
    odom_max_gap_s: float = 1.0
    #: De-skew: clouds with per-point times (PandarXT ``timestamp``, Velodyne ``time``,
    #: Ouster ``t``) are moved into the sensor frame at the header stamp with the buffered
    #: odometry before the model and the registration (a 1 m/s robot smears a 10 Hz sweep by
    #: 10 cm); the sweep is cut into ``deskew_bins`` time bins, one odometry pose each.
    deskew: bool = True
    deskew_bins: int = 64
    #: The map mesh on the latched ``map_mesh`` topic (visualization_msgs/Marker
    #: TRIANGLE_LIST) for RViz, decimated to at most this many triangles (0: not published).
    map_mesh_max_triangles: int = 100000
    #: The elapsed time given to the motion model is capped at this, seconds: after a long
    #: stand-still (nomotion_update_rate_hz = 0) or a jump forward in time the time-driven
    #: noise would scatter the particles far outside the building; odometry still carries
    #: the whole motion. Paper: silent (its steps are ~1 s apart).
    max_predict_dt_s: float = 10.0
    #: A stamp this much older than the newest one seen is a time jump (bag loop, simulator
    #: reset): the localizer warns, resets and re-initialises globally; a smaller step back
    #: drops the cloud as stale, seconds.
    time_jump_threshold_s: float = 1.0
    #: Diagnostics are published after every update and at least this often, seconds.
    diagnostics_period_s: float = 1.0
    #: Seed of the localizer's random generator (runs are reproducible).
    seed: int = 0
    #: Configure and activate at start-up (a plain ``ros2 run``); false: wait for a lifecycle
    #: manager (nav2's ``lifecycle_manager``) to drive configure / activate.
    autostart: bool = True


@dataclass
class LocateConfig:
    """Single-scan global localization, ``mesh-mcl locate`` (``mesh_mcl_ros.locate``; beyond
    the paper): candidate poses, scored against the mesh by the beam model of
    ``filter.map_*``, the best registered by ``refine``."""

    #: Without a model, candidate positions are the standable floor (``floors``) thinned to
    #: one point per ``grid_m`` cell; with a model, a ``grid_m`` grid of radius
    #: ``model_radius_m`` round every MoG component's mean.
    grid_m: float = 0.25
    model_radius_m: float = 2.0
    #: Sensor heights above the floor tried without a model, metres (``poses.height_min_m``
    #: to ``poses.height_max_m`` in these steps); with a model, heights within
    #: ``model_height_m`` of every component's mean.
    height_step_m: float = 0.1
    model_height_m: float = 0.3
    #: Headings: the wall-based heading search (``heading.*``); where it finds too few wall
    #: normals, ``uniform_yaws`` evenly spaced yaws (10 degrees apart: within the
    #: registration's reach, ``refine.max_step_deg``). The search reads the wall normals of
    #: ``heading_points`` of the prepared scan's points (0: all; the filter reads
    #: ``heading.normal_points`` for speed -- too few walls of the PCL room scan, 48 of the
    #: 50 needed, where all 2048 points give 204).
    uniform_yaws: int = 36
    heading_points: int = 0
    #: Two passes of the beam model: every candidate with ``coarse_beams`` beams, the best
    #: ``keep`` again with ``fine_beams``; candidates scored ``chunk`` at a time (memory:
    #: chunk x beams ray casts). A grid cell is up to 0.18 m and 0.05 m off the true pose and
    #: scores below it, so many are kept: with 256 kept and 5 registered, one of 10 as-built
    #: apartment scans lost its true cell to a wrong place that ICP could not lift (7 of 10
    #: found with 1024 and 10, 6 with 256 and 5).
    coarse_beams: int = 64
    fine_beams: int = 512
    keep: int = 1024
    chunk: int = 16384
    #: Distinct hypotheses reported: farther than ``distinct_m`` or ``distinct_deg`` from every
    #: better one; the best ``top`` of them are registered (``refine.*``) and ranked: accepted
    #: registrations first, then by the beam score at the registered pose.
    distinct_m: float = 1.0
    distinct_deg: float = 20.0
    top: int = 10
    #: The answer is called ambiguous when the two best registered hypotheses score within
    #: this of each other (scores: the log-likelihood of ``fine_beams`` beams, nats, without
    #: ``filter.map_weight``). Identical storeys tie exactly; in the stairwell world a scan on
    #: the top storey scored 93 there and 88 on the ground floor.
    ambiguous_margin: float = 20.0
    #: The localizer (node, ``localize-bag``) starts every global (re-)initialisation from
    #: the search of its first scan instead of particles spread over the whole building:
    #: ``off``; ``map`` (every floor cell, no model: seconds to a minute a search, see
    #: README "Locating one scan"); ``auto``: ``map`` without a model, ``off`` with one.
    #: (Searching round the model's MoG instead, 20x faster, cost the apartment model
    #: Continuous 0.90 -> 0.87: the MoG of one scan is often wrong, and a seed there
    #: replaces the uniform prior's hedge; docs/studies/locate_seed.) The particles are
    #: drawn round the hypotheses (``locate.seed_poses``,
    #: ``filter.init_sigma_*``). Without a ``node.model_file`` the localizer runs without a
    #: trained model: seeded by the search, weighed by the map likelihood alone
    #: (``filter.map_likelihood`` must be on).
    seed_filter: str = 'auto'
    #: Search again (and reseed) after this many updates in a row without a converged
    #: estimate or with the map term left out (a converged cloud that the scans no longer
    #: fit, ``filter.map_min_inliers``); 0: only at (re-)initialisation. Without a model
    #: nothing else brings a lost filter back: in the light as-built apartment (evaluation
    #: seed 2, filter seeds 3-5) a walk whose first scan put the cloud on a wrong place that
    #: fits the scans now and then was found at step 41 with 10, never with 30
    #: (model-free Continuous 0.918 -> 0.962; docs/studies/locate_seed).
    seed_retry_updates: int = 10


@dataclass
class InitialPoseConfig:
    """A known start pose (nav2_amcl's ``set_initial_pose`` and ``initial_pose.x / y / z /
    yaw``; here ``initial_pose.set`` and the same four names): applied when the node first
    activates, the particles drawn around it with ``filter.init_sigma_*``. Base pose in
    ``node.global_frame_id``; metres, radians."""

    set: bool = False
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0


@dataclass
class Config:
    """All sections. ``Config()`` is the documented default."""

    sensor: SensorConfig = field(default_factory=SensorConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    floors: FloorConfig = field(default_factory=FloorConfig)
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    poses: PoseConfig = field(default_factory=PoseConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    heading: HeadingConfig = field(default_factory=HeadingConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    node: NodeConfig = field(default_factory=NodeConfig)
    initial_pose: InitialPoseConfig = field(default_factory=InitialPoseConfig)
    locate: LocateConfig = field(default_factory=LocateConfig)

    # ------------------------------------------------------------------ dict / YAML
    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict, with ``schema_version``."""
        d = dataclasses.asdict(self)
        d['schema_version'] = SCHEMA_VERSION
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> Config:
        """Build from a (partial) nested dict; unknown keys raise :class:`ConfigError`."""
        cfg = cls()
        data = dict(data or {})
        version = data.pop('schema_version', SCHEMA_VERSION)
        if version != SCHEMA_VERSION:
            raise ConfigError(
                f'config schema version {version} is not supported (this build reads '
                f'{SCHEMA_VERSION}); re-create the file with "mesh-mcl config dump"')
        for section, values in data.items():
            if not isinstance(values, dict):
                raise ConfigError(f'config section "{section}" must be a mapping')
            for key, value in values.items():
                cfg.set(f'{section}.{key}', value)
        return cfg

    @classmethod
    def load(cls, path: str | Path) -> Config:
        """Read a YAML file (a partial file overrides only what it names)."""
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f'config file {path} does not exist')
        with path.open() as f:
            data = yaml.safe_load(f) or {}
        if not isinstance(data, dict):
            raise ConfigError(f'{path}: top level must be a mapping of sections')
        # A ROS parameter file nests everything under <node>: ros__parameters.
        if len(data) == 1 and isinstance(next(iter(data.values())), dict) \
                and 'ros__parameters' in next(iter(data.values())):
            data = unflatten(next(iter(data.values()))['ros__parameters'])
        return cls.from_dict(data)

    def dump(self, path: str | Path) -> None:
        """Write the full resolved config as YAML."""
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with Path(path).open('w') as f:
            yaml.safe_dump(self.to_dict(), f, sort_keys=False)

    # ------------------------------------------------------------------ dotted access
    def flat(self) -> dict[str, Any]:
        """``{'filter.num_particles': 1000, ...}`` (the ROS parameter names)."""
        out = {}
        for section in dataclasses.fields(self):
            obj = getattr(self, section.name)
            for f in dataclasses.fields(obj):
                out[f'{section.name}.{f.name}'] = getattr(obj, f.name)
        return out

    def get(self, dotted: str) -> Any:
        section, key = _split(dotted)
        return getattr(getattr(self, section), key)

    def set(self, dotted: str, value: Any) -> None:
        """Set one value, coerced and type-checked against the field's annotation."""
        section, key = _split(dotted)
        if not hasattr(self, section) or section == 'schema_version':
            raise ConfigError(f'unknown config section "{section}" (in "{dotted}")')
        obj = getattr(self, section)
        hints = typing.get_type_hints(type(obj))
        if key not in hints:
            known = ', '.join(f.name for f in dataclasses.fields(obj))
            raise ConfigError(f'unknown config key "{dotted}"; section "{section}" has: {known}')
        setattr(obj, key, _coerce(dotted, value, hints[key]))

    def override(self, items: list[str]) -> Config:
        """Apply ``section.key=value`` strings (CLI ``--set``); values are parsed as YAML."""
        for item in items:
            if '=' not in item:
                raise ConfigError(f'override "{item}" must look like section.key=value')
            k, v = item.split('=', 1)
            self.set(k.strip(), yaml.safe_load(v))
        return self


def unflatten(flat: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """``{'a.b': 1}`` or ``{'a': {'b': 1}}`` -> ``{'a': {'b': 1}}`` (ROS params)."""
    out: dict[str, Any] = {}
    for k, v in flat.items():
        name = f'{prefix}.{k}' if prefix else k
        if isinstance(v, dict):
            for section, values in unflatten(v, name).items():
                out.setdefault(section, {}).update(values)
            continue
        section, key = _split(name)
        out.setdefault(section, {})[key] = v
    return out


def _split(dotted: str) -> tuple[str, str]:
    parts = dotted.split('.')
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f'config name "{dotted}" must be section.key')
    return parts[0], parts[1]


def _coerce(name: str, value: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    try:
        if hint is bool:
            if isinstance(value, bool):
                return value
            raise TypeError
        if hint is int:
            if isinstance(value, bool) or float(value) != int(value):
                raise TypeError
            return int(value)
        if hint is float:
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if hint is str:
            if not isinstance(value, str):
                raise TypeError
            return value
        if origin is list:
            (inner,) = typing.get_args(hint)
            if not isinstance(value, (list, tuple)):
                raise TypeError
            return [_coerce(name, v, inner) for v in value]
    except (TypeError, ValueError):
        raise ConfigError(f'config value {name}={value!r} is not a valid {hint}') from None
    return value
