import math

import numpy as np
import pytest
import torch

from gcr.agents import speed
from gcr.agents.networks import (
    EnsembleCritic,
    EnsembleLayerNorm,
    EnsembleLinear,
    LoopCritic,
    TanhGaussianActor,
    _NormTanh,
    random_shift,
)


def test_batched_ensemble_equals_a_loop_of_modules_forward_and_backward():
    torch.manual_seed(0)
    ens = EnsembleCritic(5, 7 + 2, (16, 16))
    loop = LoopCritic.from_ensemble(ens)
    x, a = torch.randn(8, 7), torch.randn(8, 2)
    q_ens, q_loop = ens(x, a), loop(x, a)
    assert q_ens.shape == (5, 8)
    torch.testing.assert_close(q_ens, q_loop, rtol=1e-5, atol=1e-5)
    # Members are independent: each member's output has its own gradient.
    q_ens[2].sum().backward()
    lin0 = ens.net[0]
    assert lin0.weight.grad[2].abs().sum() > 0 and lin0.weight.grad[[0, 1, 3, 4]].abs().sum() == 0
    q_loop[2].sum().backward()
    torch.testing.assert_close(lin0.weight.grad[2].T, loop.nets[2][0].weight.grad, rtol=1e-4, atol=1e-6)


def test_fused_norm_tanh_has_the_exact_gradient_of_layer_norm_affine_tanh():
    """The eager critic's fused LayerNorm → affine → tanh node against autograd's finite differences."""
    torch.manual_seed(1)
    norm = EnsembleLayerNorm(3, 6).double()
    with torch.no_grad():
        norm.weight.uniform_(0.5, 1.5)
        norm.bias.uniform_(-0.5, 0.5)
    h = torch.randn(3, 4, 6, dtype=torch.float64, requires_grad=True)
    w, b = norm.weight, norm.bias
    assert torch.autograd.gradcheck(lambda h, w, b: _NormTanh.apply(h, w, b, 1e-5), (h, w, b))
    torch.testing.assert_close(norm.tanh(h), torch.tanh(norm(h)))
    members = torch.tensor([2, 0])  # a subset of members (the target critics) picks their own γ, β
    torch.testing.assert_close(norm.tanh(h[:2], members), torch.tanh(norm(h[:2], members)))


def test_fused_norm_tanh_normalises_bf16_input_in_fp32_like_autocast():
    norm = EnsembleLayerNorm(2, 8)
    h = torch.randn(2, 4, 8).bfloat16().requires_grad_(True)
    y = norm.tanh(h)
    assert y.dtype == torch.float32  # autocast runs layer_norm in fp32 too
    torch.testing.assert_close(y, torch.tanh(norm(h.float())))
    y.sum().backward()
    assert h.grad.dtype == torch.bfloat16


def test_ensemble_gradients_equal_the_loop_for_every_parameter():
    torch.manual_seed(2)
    ens = EnsembleCritic(3, 5, (16, 16))
    with torch.no_grad():  # LayerNorm gains away from 1 so that their gradients matter
        for m in ens.net:
            if isinstance(m, EnsembleLayerNorm):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.5, 0.5)
    loop = LoopCritic.from_ensemble(ens)
    x, a = torch.randn(8, 3), torch.randn(8, 2, requires_grad=True)
    g = torch.randn(3, 8)
    (ens(x, a) * g).sum().backward()
    ga = a.grad.clone()
    a.grad = None
    (loop(x, a) * g).sum().backward()
    torch.testing.assert_close(ga, a.grad, rtol=1e-4, atol=1e-6)
    ens_params = [m for m in ens.net if isinstance(m, (EnsembleLinear, EnsembleLayerNorm))]
    for i, net in enumerate(loop.nets):
        mods = [m for m in net if isinstance(m, (torch.nn.Linear, torch.nn.LayerNorm))]
        for e, m in zip(ens_params, mods):
            gw = e.weight.grad[i].T if isinstance(m, torch.nn.Linear) else e.weight.grad[i, 0]
            torch.testing.assert_close(gw, m.weight.grad, rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(e.bias.grad[i].reshape(-1), m.bias.grad, rtol=1e-4, atol=1e-6)


@pytest.mark.skipif(not speed.onednn_support(torch.device("cpu"))[0], reason="this torch has no oneDNN")
def test_the_ensemble_through_onednn_equals_torchs_batched_matmul_forward_and_backward():
    """Every parameter's gradient and the action's, for all members and for a subset (the target's 2)."""
    torch.manual_seed(3)
    ens = EnsembleCritic(4, 6 + 2, (32, 32))
    x = torch.randn(16, 6)
    g = torch.randn(4, 16)
    out = {}
    for on in (False, True):
        ens.use_onednn(on)
        ens.zero_grad()
        a = torch.randn(16, 2, generator=torch.Generator().manual_seed(0)).requires_grad_(True)
        q = ens(x, a)
        (q * g).sum().backward()
        sub = ens(x, a.detach(), members=torch.tensor([3, 1]))
        out[on] = (q.detach(), a.grad, [p.grad.clone() for p in ens.parameters()], sub.detach())
    (q0, ga0, gp0, _), (q1, ga1, gp1, s1) = out[False], out[True]
    assert [m.onednn for m in ens.net if isinstance(m, EnsembleLinear)] == [True] * 3
    torch.testing.assert_close(q1, q0, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(s1, q0[[3, 1]], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ga1, ga0, rtol=1e-4, atol=1e-6)
    for got, want in zip(gp1, gp0):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)
    # A broadcast gradient (all strides 0, from a plain sum) is copied first: oneDNN would take it slowly.
    xs, ws = torch.randn(3, 8, 5, requires_grad=True), torch.randn(3, 5, 4, requires_grad=True)
    want = torch.autograd.grad(torch.bmm(xs, ws).sum(), (xs, ws))
    for got, ref in zip(torch.autograd.grad(speed.onednn_bmm(xs, ws).sum(), (xs, ws)), want):
        torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # bf16 autocast keeps torch's matmul (oneDNN's bf16 already)
        torch.testing.assert_close(ens(x, a.detach()), q0, rtol=0.05, atol=0.05)


def test_members_start_different():
    ens = EnsembleCritic(4, 6, (8,))
    w = ens.net[0].weight
    assert not torch.allclose(w[0], w[1])


def test_tanh_gaussian_log_prob_matches_torch_distributions():
    torch.manual_seed(0)
    actor = TanhGaussianActor(6, 3, (32, 32), -10.0, 2.0)
    feats = torch.randn(64, 6)
    g = torch.Generator().manual_seed(3)
    a, logp = actor(feats, g)
    assert a.shape == (64, 3) and logp.shape == (64,) and a.abs().max() <= 1.0
    mean, log_std = actor.dist_params(feats)
    base = torch.distributions.Normal(mean, log_std.exp())
    u = torch.atanh(a.clamp(-1 + 1e-6, 1 - 1e-6))
    ref = (base.log_prob(u) - torch.log1p(-(torch.tanh(u) ** 2) + 1e-12)).sum(-1)
    ok = a.abs().max(-1).values < 0.999  # atanh loses precision at the edges
    torch.testing.assert_close(logp[ok], ref[ok], rtol=1e-3, atol=1e-3)
    det, _ = actor(feats, deterministic=True)
    torch.testing.assert_close(det, torch.tanh(mean))
    assert math.isfinite(float(logp.detach().sum()))


def test_random_shift_keeps_shape_and_translates_content():
    img = torch.zeros(6, 12, 12, 3, dtype=torch.uint8)
    img[:, 5, 5] = 255  # one bright pixel in the middle
    g = torch.Generator().manual_seed(0)
    out = random_shift(img, 4, g)
    assert out.shape == img.shape and out.dtype == torch.uint8
    for i in range(6):
        ys, xs = torch.nonzero(out[i, :, :, 0], as_tuple=True)
        assert len(ys) == 1 and abs(int(ys[0]) - 5) <= 4 and abs(int(xs[0]) - 5) <= 4
    moved = [tuple(torch.nonzero(out[i, :, :, 0])[0].tolist()) for i in range(6)]
    assert len(set(moved)) > 1  # each image gets its own shift
    assert torch.equal(random_shift(img, 0, g), img)


def test_random_shift_replicates_edges():
    img = torch.arange(10, dtype=torch.uint8).view(1, 1, 10, 1).expand(200, 10, 10, 3).contiguous()
    out = random_shift(img, 4, torch.Generator().manual_seed(1)).numpy()
    # Every row is the original row shifted by s in [-4, 4] with its end values repeated.
    for row in out[:, 0, :, 0]:
        s = int(row[5]) - 5
        np.testing.assert_array_equal(row, np.clip(np.arange(10) + s, 0, 9))
    assert len({int(r[5]) for r in out[:, 0, :, 0]}) == 9
