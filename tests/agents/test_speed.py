"""The learner's fast paths (bf16 matmuls, torch.compile, fused Adam) against the fp32 eager reference."""

import shutil
import warnings

import numpy as np
import pytest
import torch

from gcr.agents import ObsSpec, SACAgent, SACConfig, speed
from gcr.agents.networks import Tanh

SPEC = ObsSpec(action_dim=3, proprio_dim=5, privileged_dim=4)
SMALL = dict(hidden_dims=(32, 32), num_critics=4, batch_size=16, utd=2)


def _batches(batch_factory, n=6, size=32):
    out = []
    for i in range(n):
        b = batch_factory(SPEC, size, seed=i)
        b["reward"] = 10 * b["reward"]
        out.append(b)
    return out


def _run(batches, **cfg):
    agent = SACAgent(SPEC, SACConfig(**SMALL, **cfg), seed=0)
    infos = [agent.update(b) for b in batches]
    params = torch.cat([p.detach().flatten().float() for m in (agent.critic, agent.actor) for p in m.parameters()])
    return agent, infos, params


def _rel(a, b, atol=1e-3):
    """Relative error, with ``atol`` for values near zero (a mean Q of -0.009 has no relative scale)."""
    return abs(a - b) / max(atol, abs(b))


def test_tanh_inside_compiled_code_is_tanh():
    x = torch.linspace(-12, 12, 2001)
    torch.testing.assert_close(2.0 * torch.sigmoid(2.0 * x) - 1.0, torch.tanh(x), rtol=0, atol=2e-7)
    assert isinstance(Tanh(), torch.nn.Tanh)
    xg = x.clone().requires_grad_(True)
    y = Tanh()(xg)  # eager: the same formula in place, with tanh's backward
    torch.testing.assert_close(y, torch.tanh(x), rtol=0, atol=2e-7)
    (g,) = torch.autograd.grad(y, xg, torch.ones_like(x))
    torch.testing.assert_close(g, 1 - torch.tanh(x) ** 2, rtol=0, atol=5e-7)


@pytest.mark.skipif(not speed.bf16_support(torch.device("cpu"))[0], reason="this CPU has no bf16 units")
def test_bf16_matches_the_fp32_reference_within_tolerance(batch_factory):
    """Stated tolerance: losses within 2 % and weights within 1 % (relative norm) after 6 updates."""
    batches = _batches(batch_factory)
    _, ref, p_ref = _run(batches, bf16=False, compile=False)
    agent, got, p = _run(batches, bf16=True, compile=False)
    assert agent.bf16
    for r, g in zip(ref, got):
        # Q relative to 1 reward unit at least: rewards here are 0 or 10, a mean Q near 0 has no scale
        assert _rel(g["critic_loss"], r["critic_loss"]) < 2e-2 and _rel(g["q_mean"], r["q_mean"], 1.0) < 2e-2
        # The actor loss is -Q + alpha log pi: Q's scale too (it was -0.008 here, off by 3 % on an AVX-512 EPYC)
        assert _rel(g["actor_loss"], r["actor_loss"], 0.1) < 2e-2
    assert float((p - p_ref).norm() / p_ref.norm()) < 1e-2
    assert not torch.equal(p, p_ref)  # bf16 really ran


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C++ compiler for inductor")
def test_compiled_fp32_matches_eager_fp32(batch_factory):
    batches = _batches(batch_factory, n=3)
    _, ref, p_ref = _run(batches, bf16=False, compile=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", speed.SpeedFallbackWarning)  # a silent fallback would pass vacuously
        agent, got, p = _run(batches, bf16=False, compile=True)
    assert agent._critic_fn.compiled is not None and agent._critic_fn.failed is None
    for r, g in zip(ref, got):
        assert _rel(g["critic_loss"], r["critic_loss"]) < 1e-4 and _rel(g["actor_loss"], r["actor_loss"]) < 1e-4
    assert float((p - p_ref).norm() / p_ref.norm()) < 1e-4


def test_a_compile_failure_falls_back_to_eager_fp32_with_one_warning(batch_factory, monkeypatch):
    def broken(fn, **kw):
        def run(*a):
            raise RuntimeError("no working C++ compiler (test)")

        return run

    monkeypatch.setattr(torch, "compile", broken)
    batches = _batches(batch_factory, n=2)
    _, ref, p_ref = _run(batches, bf16=False, compile=False)
    with pytest.warns(speed.SpeedFallbackWarning, match="no working C\\+\\+ compiler") as rec:
        agent, got, p = _run(batches, bf16=None, compile=True)
    assert len([w for w in rec if issubclass(w.category, speed.SpeedFallbackWarning)]) == 1
    assert agent.bf16 is False and agent._actor_fn.failed  # both losses went eager fp32
    assert [g["critic_loss"] for g in got] == pytest.approx([r["critic_loss"] for r in ref], rel=1e-6)
    assert torch.allclose(p, p_ref)


def test_bf16_asked_for_without_bf16_units_runs_fp32_and_says_why(monkeypatch):
    monkeypatch.setattr(speed, "bf16_support", lambda device: (False, "this CPU has neither AMX nor AVX-512-BF16"))
    with pytest.warns(speed.SpeedFallbackWarning, match="neither AMX"):
        agent = SACAgent(SPEC, SACConfig(**SMALL, bf16=True), seed=0)
    assert agent.bf16 is False
    assert SACAgent(SPEC, SACConfig(**SMALL), seed=0).bf16 is False  # auto: quietly fp32


def test_onednn_gemms_are_the_fp32_default_on_a_cpu_and_asked_for_where_missing_says_why(monkeypatch, batch_factory):
    """None: oneDNN for an fp32 agent, not for a bf16 one; a compile failure that drops bf16 takes oneDNN
    up as an fp32 agent would; True where torch has no oneDNN warns and runs torch's matmuls."""
    if not speed.onednn_support(torch.device("cpu"))[0]:
        pytest.skip("this torch has no oneDNN")
    fp32 = SACAgent(SPEC, SACConfig(**SMALL, bf16=False), seed=0)
    assert fp32.onednn and fp32.critic.net[0].onednn and fp32.target_critic.net[0].onednn
    assert not SACAgent(SPEC, SACConfig(**SMALL, bf16=False, onednn=False), seed=0).critic.net[0].onednn
    assert speed.resolve_onednn(None, torch.device("cpu"), bf16=True) is False
    fp32._fast_path_failed("test")
    assert fp32.onednn
    # The same updates with torch's matmuls and with oneDNN's: equal to float rounding.
    batches = _batches(batch_factory, n=2)
    _, ref, p_ref = _run(batches, bf16=False, compile=False, onednn=False)
    _, got, p = _run(batches, bf16=False, compile=False, onednn=True)
    assert [g["critic_loss"] for g in got] == pytest.approx([r["critic_loss"] for r in ref], rel=1e-5)
    assert float((p - p_ref).norm() / p_ref.norm()) < 1e-5
    monkeypatch.setattr(speed, "onednn_support", lambda device: (False, "torch was built without oneDNN (test)"))
    with pytest.warns(speed.SpeedFallbackWarning, match="without oneDNN"):
        assert not SACAgent(SPEC, SACConfig(**SMALL, bf16=False, onednn=True), seed=0).onednn


def test_compile_switch_and_fused_adam():
    assert speed.compile_wanted(True) and not speed.compile_wanted(False)
    opt = speed.adam([torch.nn.Parameter(torch.zeros(3))], 1e-3, torch.device("cpu"))
    assert opt.defaults.get("fused") or opt.defaults.get("foreach")
    assert speed.keep_freed_memory() in (True, False)
    np.testing.assert_equal(speed.keep_freed_memory(), speed.keep_freed_memory())  # cached, applied once
