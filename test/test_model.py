"""Model building blocks: MoG, losses, grouping agreement, network shapes and size."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import multivariate_normal
import torch

from conftest import REPO
from mesh_mcl_ros.config import Config, ModelConfig
from mesh_mcl_ros.errors import ConfigError, InputError
from mesh_mcl_ros.model import grouping, MoG
from mesh_mcl_ros.model.decoder import Float32Linear
from mesh_mcl_ros.model.diffusion import cosine_betas
from mesh_mcl_ros.model.losses import (best_component_nll, confidence_nll, mog_log_prob,
                                       mog_nll)
from mesh_mcl_ros.model.network import build_model, count_parameters


def tiny_model_config(**overrides) -> ModelConfig:
    cfg = ModelConfig(
        num_points=256, sa_npoints=[64, 16, 4], sa_radii=[0.5, 1.0, 2.0],
        sa_nsamples=[8, 8, 8], sa_mlps=[[16, 16, 32], [32, 32, 32], [32, 32, 32]],
        global_mlp=[32, 32], d_model=32, num_heads=2, num_layers=1, dim_feedforward=64,
        num_hypotheses=3, diffusion_steps=8, diffusion_hidden=32, diffusion_layers=2)
    for k, v in overrides.items():
        setattr(cfg, k, v)
    return cfg


# --------------------------------------------------------------------------- MoG (numpy)
def test_mog_log_likelihood_matches_scipy_and_map_estimate():
    means = np.array([[0.0, 0.0, 0.0], [5.0, 1.0, 3.0]])
    sigmas = np.array([[0.5, 0.2], [1.5, 0.4]])
    weights = np.array([0.3, 0.7])
    mog = MoG(means, sigmas, weights, beta=0.8)
    r = np.array([[0.1, -0.2, 0.05], [4.0, 2.0, 3.1], [20.0, 20.0, 20.0]])
    expected = np.log(sum(
        w * multivariate_normal(m, np.diag([s[0] ** 2, s[0] ** 2, s[1] ** 2])).pdf(r[:2])
        for m, s, w in zip(means, sigmas, weights)))
    np.testing.assert_allclose(mog.log_likelihood(r)[:2], expected[:2], rtol=1e-10)
    assert np.isfinite(mog.log_likelihood(r)[2]) and mog.log_likelihood(r)[2] < -500
    # The narrow component has the higher density at its mean despite the lower weight.
    np.testing.assert_array_equal(mog.map_estimate(), means[0])
    big = mog.log_likelihood(np.random.default_rng(0).normal(size=(2000, 3)))
    assert big.shape == (2000,)


def test_mog_rejects_bad_parameters():
    with pytest.raises(InputError):
        MoG(np.zeros((2, 3)), np.array([[0.5, 0.0], [1.0, 1.0]]), np.array([0.5, 0.5]))
    with pytest.raises(InputError):
        MoG(np.zeros((1, 3)), np.ones((1, 2)), np.ones(1), beta=1.5)
    uni = MoG.from_hypotheses(np.arange(15.0).reshape(5, 3), 0.5)
    np.testing.assert_allclose(uni.weights, 0.2)
    np.testing.assert_allclose(uni.sigmas, 0.5)


# --------------------------------------------------------------------------- losses
def test_mog_nll_equals_hand_computed_two_component_value():
    r = torch.tensor([[1.0, 2.0, 0.5]], dtype=torch.float64)
    means = torch.tensor([[[1.0, 2.0, 0.0], [3.0, 2.0, 0.5]]], dtype=torch.float64)
    sigmas = torch.tensor([[[1.0, 0.5], [2.0, 1.0]]], dtype=torch.float64)
    log_w = torch.log(torch.tensor([[0.25, 0.75]], dtype=torch.float64))
    # Component 1: d = (0, 0, 0.5), maha = 0.25 / 0.25 = 1, norm = (2 pi)^-1.5 / (1 * 1 * 0.5).
    n1 = (2 * math.pi) ** -1.5 / 0.5 * math.exp(-0.5 * 1.0)
    # Component 2: d = (-2, 0, 0), maha = 4 / 4 = 1, norm = (2 pi)^-1.5 / (2 * 2 * 1).
    n2 = (2 * math.pi) ** -1.5 / 4.0 * math.exp(-0.5 * 1.0)
    expected = -math.log(0.25 * n1 + 0.75 * n2)
    assert mog_nll(r, means, sigmas, log_w).item() == pytest.approx(expected, rel=1e-12)
    assert mog_log_prob(r, means, sigmas, log_w).item() == pytest.approx(-expected, rel=1e-12)


def test_best_component_nll_is_the_winner_alone():
    r = torch.tensor([[1.0, 2.0, 0.5]], dtype=torch.float64)
    means = torch.tensor([[[1.0, 2.0, 0.0], [3.0, 2.0, 0.5]]], dtype=torch.float64)
    sigmas = torch.tensor([[[1.0, 0.5], [2.0, 1.0]]], dtype=torch.float64)
    # the same two components as above: component 1 explains r best, weights play no part
    n1 = (2 * math.pi) ** -1.5 / 0.5 * math.exp(-0.5 * 1.0)
    expected = -math.log(n1)
    assert best_component_nll(r, means, sigmas).item() == pytest.approx(expected, rel=1e-12)


def test_winner_takes_all_breaks_coinciding_hypotheses():
    """Identical components get identical MoG-NLL gradients (they can never part); the
    winner-takes-all term moves only one of them."""
    r = torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64)
    means = torch.zeros(1, 5, 3, dtype=torch.float64, requires_grad=True)
    sigmas = torch.ones(1, 5, 2, dtype=torch.float64)
    log_w = torch.log(torch.full((1, 5), 0.2, dtype=torch.float64))
    mog_nll(r, means, sigmas, log_w).sum().backward()
    g = means.grad[0, :, 2].clone()
    assert torch.allclose(g, g[0].expand(5)) and g[0] < 0
    means.grad = None
    best_component_nll(r, means, sigmas).sum().backward()
    moved = (means.grad[0].abs().sum(dim=1) > 0).sum().item()
    assert moved == 1 and means.grad[0, :, 2].min() == pytest.approx(-3.0)


def _fit_two_modes(heads: str, seed: int = 0, steps: int = 300):
    """Train a small decoder (``model.hypothesis_heads = heads``) on one fixed embedding
    whose ground truth is z = -0.5 or +0.5 with equal probability -- a scan that could be
    on either of two identical storeys. Returns the distance of each mode to its nearest
    mean, the weights and sigma_z."""
    from mesh_mcl_ros.model.decoder import MoGDecoder

    torch.manual_seed(seed)
    cfg = ModelConfig(d_model=32, num_heads=2, num_layers=2, dim_feedforward=64, dropout=0.0,
                      hypothesis_heads=heads, confidence=False)
    dec = MoGDecoder(cfg, 32)
    emb = torch.randn(1, 32)
    opt = torch.optim.Adam(dec.parameters(), lr=3e-3)
    modes = torch.tensor([[0.0, 0.0, -0.5], [0.0, 0.0, 0.5]])
    for _ in range(steps):
        r = modes[torch.randint(0, 2, (64,))]
        mu, sig, log_w, _ = dec(emb.expand(64, -1))
        loss = mog_nll(r, mu, sig + 0.01, log_w).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        mu, sig, log_w, _ = dec(emb)
    return torch.cdist(modes, mu[0]).min(dim=1).values, log_w.exp()[0], sig[0, :, 1]


def test_separate_hypothesis_heads_represent_two_storeys_a_shared_head_cannot():
    torch.set_num_threads(1)
    near, w, _ = _fit_two_modes('separate')
    assert near.max() < 0.1                        # a component on each storey
    assert sorted(w.tolist())[-2] > 0.3            # ... both of them weighted
    near, w, sz = _fit_two_modes('shared')
    # the shared head's five components coincide: one broad Gaussian between the storeys
    assert near.min() > 0.3 and sz.min() > 0.3


def test_unknown_hypothesis_heads_are_refused():
    from mesh_mcl_ros.model.decoder import MoGDecoder

    with pytest.raises(ConfigError, match='hypothesis_heads'):
        MoGDecoder(ModelConfig(hypothesis_heads='tied'), 256)


def test_confidence_nll_limits_and_formula():
    volume = 1184.0
    log_p = torch.tensor([-3.0, -400.0, 2.0], dtype=torch.float64)
    # beta -> 0: the uniform fallback, -log(1 / V) = log V, whatever p is.
    low = confidence_nll(log_p, torch.full((3,), -60.0, dtype=torch.float64), volume)
    np.testing.assert_allclose(low.numpy(), math.log(volume), rtol=1e-12)
    # beta -> 1: the plain NLL.
    high = confidence_nll(log_p[[0, 2]], torch.full((2,), 60.0, dtype=torch.float64), volume)
    np.testing.assert_allclose(high.numpy(), -log_p[[0, 2]].numpy(), rtol=1e-12)
    # In between: the paper's Eq. 3 directly.
    z = torch.tensor([0.3], dtype=torch.float64)
    beta = 1 / (1 + math.exp(-0.3))
    expected = -math.log(beta * math.exp(-3.0) + (1 - beta) / volume)
    assert confidence_nll(log_p[:1], z, volume).item() == pytest.approx(expected, rel=1e-12)
    # Tiny p stays finite (log space).
    assert torch.isfinite(confidence_nll(log_p[1:2], z, volume)).all()


# --------------------------------------------------------------------------- grouping
@pytest.mark.parametrize('start', [0, 17])
def test_fps_numpy_and_torch_agree(start):
    rng = np.random.default_rng(3)
    pts = (rng.random((600, 3)) * [6.0, 4.0, 2.5]).astype(np.float32)
    a = grouping.fps_numpy(pts, 150, start=start)
    b = grouping.fps_torch(torch.from_numpy(pts)[None], 150, start=start)[0].numpy()
    np.testing.assert_array_equal(a, b)
    assert start in a and len(np.unique(a)) == 150
    # The FPS property: the minimum pairwise distance of the sample beats a random subset's.
    sel = pts[a]
    d = np.linalg.norm(sel[:, None] - sel[None], axis=-1) + np.eye(150) * 1e9
    rnd = pts[rng.choice(600, 150, replace=False)]
    dr = np.linalg.norm(rnd[:, None] - rnd[None], axis=-1) + np.eye(150) * 1e9
    assert d.min() > 2 * dr.min()


def test_grouping_numpy_and_torch_give_the_same_balls():
    rng = np.random.default_rng(4)
    pts = (rng.random((2, 512, 3)) * [8.0, 5.0, 2.0]).astype(np.float32)
    pts[:, -20:] += 40.0  # a far cluster: balls with fewer points than nsample get padded
    npoints, radii, nsamples = [128, 32, 8], [0.5, 1.0, 2.0], [16, 8, 8]
    fn, bn = grouping.group_batch(pts, npoints, radii, nsamples)
    ft, bt = grouping.group_torch(torch.from_numpy(pts), npoints, radii, nsamples)
    level_pts = pts
    for lvl in range(3):
        np.testing.assert_array_equal(fn[lvl], ft[lvl].numpy())
        for b in range(2):
            for s in range(npoints[lvl]):
                assert set(bn[lvl][b, s]) == set(bt[lvl][b, s].numpy())
        assert bn[lvl].shape == (2, npoints[lvl], nsamples[lvl])
        # Every ball member lies within the radius of its centroid.
        cent = np.take_along_axis(level_pts, fn[lvl][..., None], axis=1)
        members = np.stack([level_pts[b][bn[lvl][b]] for b in range(2)])
        dist = np.linalg.norm(members - cent[:, :, None], axis=-1)
        assert dist.max() <= radii[lvl] + 1e-6
        level_pts = cent
    # Padding repeats the nearest point (the centroid itself for the isolated far points).
    first = bn[0][:, :, :1]
    padded = bn[0] == first
    assert padded.all(axis=2).any()


# --------------------------------------------------------------------------- networks
def test_default_decoder_size_and_output_shapes():
    cfg = Config().model
    plain = build_model(ModelConfig(**{**cfg.__dict__, 'confidence': False}))
    n = count_parameters(plain)
    assert 1.6e6 <= n <= 1.9e6, n            # the CPU recipe (issue 9): 1.73 M
    paper = Config.load(REPO / 'config' / 'paper.yaml').model
    n = count_parameters(build_model(ModelConfig(**{**paper.__dict__, 'confidence': False})))
    assert 0.8 * 2.9e6 <= n <= 1.2 * 2.9e6, n  # the paper's 2.9 M
    net = build_model(cfg).eval()
    net.set_normalization(torch.tensor([5.0, 3.0, 1.0]), 10.0)
    rng = np.random.default_rng(0)
    pts = (rng.random((2, cfg.num_points, 3)) * 8 - 4).astype(np.float32)
    fps, ball = grouping.group_batch(pts, cfg.sa_npoints, cfg.sa_radii, cfg.sa_nsamples)
    args = (torch.from_numpy(pts), [torch.from_numpy(f) for f in fps],
            [torch.from_numpy(b) for b in ball])
    with torch.no_grad():
        means, sigmas, weights, beta = net.forward_grouped(*args)
        mu, sigma, log_w, beta_logit = net.decoder(net.embed_grouped(*args))
    assert means.shape == (2, 5, 3) and sigmas.shape == (2, 5, 2) and weights.shape == (2, 5)
    assert beta.shape == (2,) and ((beta > 0) & (beta < 1)).all()
    assert (sigmas >= cfg.sigma_min_m).all()
    torch.testing.assert_close(weights.sum(-1), torch.ones(2))
    # Normalised head outputs -> metres in the map frame: centre + scale * mu.
    torch.testing.assert_close(means, torch.tensor([5.0, 3.0, 1.0]) + 10.0 * mu)
    torch.testing.assert_close(sigmas, 10.0 * sigma + cfg.sigma_min_m)
    torch.testing.assert_close(weights, log_w.exp())
    torch.testing.assert_close(beta, torch.sigmoid(beta_logit))


def test_diffusion_head_shapes_and_schedule():
    betas = cosine_betas(50)
    abar = torch.cumprod(1 - betas, 0)
    assert abar[-1] < 1e-3 and abar[0] > 0.99
    cfg = tiny_model_config(head='diffusion')
    net = build_model(cfg)
    net.set_normalization(torch.zeros(3), 4.0)
    pts = torch.rand(3, 256, 3) * 4
    fps, ball = grouping.group_torch(pts, cfg.sa_npoints, cfg.sa_radii, cfg.sa_nsamples)
    loss = net.loss_grouped(pts, fps, ball, torch.rand(3, 3), 100.0)
    assert loss.shape == (3,) and torch.isfinite(loss).all()
    net.eval()
    means, sigmas, weights, beta = net.forward_grouped(pts, fps, ball)
    assert means.shape == (3, 5, 3)
    assert (means.abs() <= 4.0 + 1e-5).all()  # x0 clipped to the normalised box
    torch.testing.assert_close(sigmas, torch.full((3, 5, 2), 0.5))
    torch.testing.assert_close(weights, torch.full((3, 5), 0.2))
    torch.testing.assert_close(beta, torch.ones(3))


def test_float32_heads_under_bf16_autocast():
    lin = Float32Linear(16, 3)
    ref = torch.nn.Linear(16, 3)
    ref.load_state_dict(lin.state_dict())
    x = torch.randn(4, 5, 16)
    with torch.autocast('cpu', dtype=torch.bfloat16):
        y = lin(x)
    assert y.dtype == torch.float32
    torch.testing.assert_close(y, ref(x))


def test_build_model_rejects_unknown_head():
    with pytest.raises(ConfigError):
        build_model(tiny_model_config(head='transformer'))


def test_sparse_clouds_still_give_every_centroid():
    """Fewer distinct points than centroids at every level (issue 10: a closet, a sensor
    facing a wall): exactly the configured number of centroids, valid balls."""
    rng = np.random.default_rng(0)
    distinct = rng.normal(size=(20, 3)).astype(np.float32) * 3
    cloud = distinct[rng.integers(0, 20, 256)]
    npoints, radii, nsamples = [64, 32, 24], [0.5, 1.0, 2.0], [8, 8, 8]
    fps, ball = grouping.group_cloud(cloud, npoints, radii, nsamples)
    assert [len(f) for f in fps] == npoints
    assert [b.shape for b in ball] == [(64, 8), (32, 8), (24, 8)]
    assert len(grouping.fps_numpy(cloud, 64)) == 64
    fb, bb = grouping.group_batch(np.stack([cloud, cloud[::-1].copy()]), npoints, radii,
                                  nsamples)
    assert [f.shape for f in fb] == [(2, 64), (2, 32), (2, 24)]
    level = cloud
    for f, b, r in zip(fps, ball, radii):
        cent = level[f]
        d = np.linalg.norm(level[b] - cent[:, None, :], axis=2)
        assert d.max() <= r + 1e-6
        level = cent


def _graph_names(fn) -> set[str]:
    seen, names, stack = set(), set(), [fn]
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        names.add(type(node).__name__)
        stack.extend(parent for parent, _ in node.next_functions)
    return names


def test_training_graph_has_no_in_place_op_on_a_view():
    """An in-place ReLU on the reshaped BatchNorm output made autograd copy every gradient
    into a zero-filled base (CopySlices, a quarter of a CPU training step)."""
    cfg = tiny_model_config()
    net = build_model(cfg).train()
    torch.manual_seed(0)
    pts = torch.randn(2, cfg.num_points, 3) * 3
    fps, ball = net.encoder.group(pts)
    loss = net.loss_grouped(pts, fps, ball, torch.zeros(2, 3), 100.0).mean()
    names = _graph_names(loss.grad_fn)
    assert 'ReluBackward0' in names and 'NativeBatchNormBackward0' in names
    assert 'CopySlices' not in names, sorted(names)
