"""The GCR losses against values worked out by hand, their gradient directions, and the SC/IC bound."""

import math

import pytest
import torch

from gcr.reward.losses import (
    GCRLossConfig,
    cosine,
    gcr_loss,
    goal_contrastive_ic,
    goal_contrastive_sc,
    log_mean_exp,
    potential,
    vip_loss,
)

SQ = 1 / math.sqrt(2)


def _vip_case():
    # Sample 0: cos(o_0,g)=1, cos(o_t,g)=0, cos(o_t+1,g)=1; sample 1: cos(o_0,g)=0, both transitions at g.
    e_init = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    e_goal = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    e_t = torch.tensor([[0.0, 1.0], [2.0, 0.0]])
    e_next = torch.tensor([[3.0, 0.0], [1.0, 0.0]])
    return e_init, e_goal, e_t, e_next


def test_vip_matches_hand_computation():
    # V = cos / (1 - 0.98) = 50 cos. Exponents V_t - 0.98 V_t+1 + 1: sample 0: 0 - 49 + 1 = -48,
    # sample 1: 50 - 49 + 1 = 2. Initial term: -(1 + 0)/2.
    td = math.log((math.exp(-48) + math.exp(2)) / 2)
    loss, stats = vip_loss(*_vip_case(), gamma=0.98, num_negatives=0)
    assert stats["vip/init"].item() == pytest.approx(-0.5)
    assert stats["vip/td"].item() == pytest.approx(td, rel=1e-6)
    assert loss.item() == pytest.approx(-0.5 + td, rel=1e-6)


def test_vip_negative_rounds_share_one_log_mean_exp():
    # Both goals are the same image, so any permutation gives the same exponents as above: the
    # rounds' B·rounds exponents under one log-mean-exp give the positive term once, not 3 times.
    td = math.log((math.exp(-48) + math.exp(2)) / 2)
    loss, stats = vip_loss(*_vip_case(), gamma=0.98, num_negatives=3, generator=torch.Generator().manual_seed(0))
    assert stats["vip/negatives"].item() == pytest.approx(td, rel=1e-6)
    assert loss.item() == pytest.approx(-0.5 + 2 * td, rel=1e-6)


def test_vip_negatives_match_a_hand_computation_with_fixed_permutations():
    """Three rounds with known permutations, every exponent written out with Python floats."""
    e_init, e_goal, e_t, e_next = _vip_case()
    e_goal = torch.tensor([[1.0, 0.0], [0.0, 1.0]])  # now the goals differ
    ref = torch.Generator().manual_seed(3)
    perms = [torch.randperm(2, generator=ref).tolist() for _ in range(3)]
    _, stats = vip_loss(e_init, e_goal, e_t, e_next, num_negatives=3, generator=torch.Generator().manual_seed(3))

    def cos(a, b):
        a, b = a.tolist(), b.tolist()
        return sum(x * y for x, y in zip(a, b)) / math.sqrt(sum(x * x for x in a) * sum(y * y for y in b))

    exps = [
        50 * cos(e_t[p[i]], e_goal[i]) - 0.98 * 50 * cos(e_next[p[i]], e_goal[i]) + 1 for p in perms for i in range(2)
    ]
    expected = math.log(sum(math.exp(x) for x in exps) / len(exps))
    assert stats["vip/negatives"].item() == pytest.approx(expected, rel=1e-6)


def test_vip_negatives_one_term_not_three_on_a_random_case():
    # The case (B = 16, D = 32, gamma 0.98): one log-mean-exp over all 48 exponents, well
    # below the old sum of three per-round terms.
    torch.manual_seed(0)
    x = [torch.randn(16, 32) for _ in range(4)]
    _, stats = vip_loss(*x, gamma=0.98, num_negatives=3, generator=torch.Generator().manual_seed(1))
    ref = torch.Generator().manual_seed(1)
    rounds = []
    for _ in range(3):
        p = torch.randperm(16, generator=ref)
        rounds.append(50 * cosine(x[2][p], x[1]) - 49 * cosine(x[3][p], x[1]) + 1)
    one = log_mean_exp(torch.cat(rounds)).item()
    per_round_sum = sum(log_mean_exp(r).item() for r in rounds)
    assert stats["vip/negatives"].item() == pytest.approx(one, rel=1e-6)
    assert per_round_sum > 2 * one > 0


def test_vip_negatives_score_other_videos_against_this_goal():
    e_init, e_goal, e_t, e_next = _vip_case()
    e_goal = torch.tensor([[1.0, 0.0], [0.0, 1.0]])  # now the goals differ
    gen = torch.Generator().manual_seed(0)
    perm = torch.randperm(2, generator=torch.Generator().manual_seed(0))
    _, stats = vip_loss(e_init, e_goal, e_t, e_next, num_negatives=1, generator=gen)
    x = 50 * cosine(e_t[perm], e_goal) - 49 * cosine(e_next[perm], e_goal) + 1
    assert stats["vip/negatives"].item() == pytest.approx(log_mean_exp(x).item(), rel=1e-6)


def test_vip_is_finite_for_half_precision_inputs():
    torch.manual_seed(0)
    x = [torch.randn(64, 16).half() * 100 for _ in range(4)]
    x[3] = -x[1]  # worst case: exponent near 1 + 50 + 49 = 100, exp overflows fp16 and nearly fp32
    loss, _ = vip_loss(*x)
    assert loss.dtype == torch.float32 and torch.isfinite(loss)


def test_sc_and_ic_match_hand_computation():
    g = torch.tensor([[1.0, 0.0]])
    g_pos = torch.tensor([[0.0, 1.0]])  # S(g, g') = 0
    g_neg = torch.tensor([[[1.0, 1.0], [1.0, 0.0]]])  # S = 1/sqrt(2), 1
    assert goal_contrastive_sc(g, g_pos, g_neg[:, 0]).item() == pytest.approx(SQ, rel=1e-6)
    assert goal_contrastive_sc(g, g_pos, g_neg, omega1=2, omega2=3).item() == pytest.approx(3 * (SQ + 1) / 2, rel=1e-6)
    ic = math.log((math.exp(2 * SQ) + math.exp(2.0)) / 2)
    assert goal_contrastive_ic(g, g_pos, g_neg, omega2=2).item() == pytest.approx(ic, rel=1e-6)


def test_sc_is_a_lower_bound_of_ic():
    torch.manual_seed(1)
    g, g_pos = torch.randn(32, 8), torch.randn(32, 8)
    g_neg = torch.randn(32, 5, 8)
    sc, ic = goal_contrastive_sc(g, g_pos, g_neg), goal_contrastive_ic(g, g_pos, g_neg)
    assert ic.item() > sc.item() + 1e-4  # Jensen: log E exp(x) >= E x
    same = g_neg[:, :1].expand(-1, 5, -1)  # equal negatives: equality
    assert goal_contrastive_ic(g, g_pos, same).item() == pytest.approx(
        goal_contrastive_sc(g, g_pos, same).item(), abs=1e-6
    )


def test_shared_negative_pool_broadcasts():
    g, g_pos, pool = torch.randn(4, 8), torch.randn(4, 8), torch.randn(6, 8)
    assert torch.allclose(goal_contrastive_ic(g, g_pos, pool), goal_contrastive_ic(g, g_pos, pool.expand(4, 6, 8)))
    with pytest.raises(ValueError, match="negatives"):
        goal_contrastive_sc(g, g_pos, torch.randn(2, 3, 8))


@pytest.mark.parametrize("variant", ["sc", "ic"])
def test_gradients_pull_positives_and_push_negatives(variant):
    torch.manual_seed(2)
    g = torch.randn(16, 8)
    g_pos = torch.randn(16, 8, requires_grad=True)
    g_neg = torch.randn(16, 3, 8, requires_grad=True)
    fn = goal_contrastive_sc if variant == "sc" else goal_contrastive_ic
    fn(g, g_pos, g_neg).backward()
    with torch.no_grad():
        pos_after, neg_after = g_pos - 0.1 * g_pos.grad, g_neg - 0.1 * g_neg.grad
        assert cosine(g, pos_after).mean() > cosine(g, g_pos).mean()
        assert cosine(g.unsqueeze(1), neg_after).mean() < cosine(g.unsqueeze(1), g_neg).mean()


def test_gcr_loss_composes_and_handles_an_empty_negative_buffer():
    e = _vip_case()
    g, g_pos, g_neg = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]]), torch.tensor([[1.0, 1.0]])
    vip, _ = vip_loss(*e, num_negatives=0)
    # One k for every term: LIV's 50 by default, so the SC term is 50·(−0 + 1/√2).
    total, stats = gcr_loss(*e, g, g_pos, g_neg, GCRLossConfig(num_negatives=0, contrastive="sc"))
    assert total.item() == pytest.approx(vip.item() + 50 * SQ, rel=1e-6)
    assert stats["gcr/neg_sim"].item() == pytest.approx(SQ, rel=1e-6)
    vip1, _ = vip_loss(*e, num_negatives=0, scale=1.0)
    total1, _ = gcr_loss(*e, g, g_pos, g_neg, GCRLossConfig(num_negatives=0, contrastive="sc", value_scale=1.0))
    assert total1.item() == pytest.approx(vip1.item() + SQ, rel=1e-6)
    empty, _ = gcr_loss(*e, g, g_pos, torch.empty(0, 2), GCRLossConfig(num_negatives=0, contrastive="ic"))
    assert empty.item() == pytest.approx(vip.item(), rel=1e-6)  # S(g, g') = 0: positive term is 0
    only_vip, _ = gcr_loss(*e, g, g_pos, g_neg, GCRLossConfig(num_negatives=0, contrastive="none"))
    assert only_vip.item() == pytest.approx(vip.item())
    with pytest.raises(ValueError):
        GCRLossConfig(contrastive="triplet")


def test_vip_training_orders_frames_by_time():
    """Free embeddings of one toy video: minimising L_VIP makes S(o_t, g) grow with t."""
    torch.manual_seed(0)
    T = 20
    emb = torch.nn.Parameter(torch.randn(T, 8))
    opt = torch.optim.Adam([emb], lr=0.05)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(300):
        s = torch.randint(0, T - 2, (64,), generator=gen)
        e = torch.full_like(s, T - 1)  # goals from the end of the video (alpha = 0.95)
        t = (s + (torch.rand(64, generator=gen) * (e - s)).long()).clamp(max=T - 2)
        t1 = torch.minimum(t + 1, e)
        loss, _ = vip_loss(emb[s], emb[e], emb[t], emb[t1], num_negatives=0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-20:]) / 20 < sum(losses[:20]) / 20
    phi = potential(cosine(emb.detach(), emb.detach()[-1]))
    ranks = torch.argsort(torch.argsort(phi)).float()
    spearman = torch.corrcoef(torch.stack([ranks, torch.arange(T).float()]))[0, 1]
    assert spearman > 0.8 and 0.0 <= phi.min() and phi.max() <= 1.0


def test_paper_eq1_without_livs_scale_does_not_order_frames():
    """Why the default k is LIV's: V = S (Eq. (1) as printed) leaves frames out of time order."""
    torch.manual_seed(0)
    T = 20
    result = {}
    for k in (None, 1.0):
        emb = torch.nn.Parameter(torch.randn(T, 8, generator=torch.Generator().manual_seed(0)))
        opt = torch.optim.Adam([emb], lr=0.05)
        gen = torch.Generator().manual_seed(0)
        for _ in range(600):
            s = torch.randint(0, T - 2, (64,), generator=gen)
            e = torch.full_like(s, T - 1)
            t = (s + (torch.rand(64, generator=gen) * (e - s)).long()).clamp(max=T - 2)
            loss, _ = vip_loss(emb[s], emb[e], emb[t], emb[torch.minimum(t + 1, e)], num_negatives=0, scale=k)
            opt.zero_grad()
            loss.backward()
            opt.step()
        ranks = torch.argsort(torch.argsort(cosine(emb.detach(), emb.detach()[-1]))).float()
        result[k] = torch.corrcoef(torch.stack([ranks, torch.arange(T).float()]))[0, 1].item()
    assert result[None] > 0.95 and result[1.0] < 0.9
