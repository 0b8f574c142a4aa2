import numpy as np
import pytest
import torch

from gcr.reward.shaping import ShapingConfig, shaped_reward


def test_delta_and_absolute_by_hand():
    r, phi, phi_next = np.array([0.0, 1.0]), np.array([0.2, 0.5]), np.array([0.6, 0.4])
    np.testing.assert_allclose(shaped_reward(r, phi, phi_next), [10 * 0.4, 10 + 10 * -0.1], rtol=1e-6)
    np.testing.assert_allclose(shaped_reward(r, phi, phi_next, ShapingConfig("absolute")), [6.0, 14.0], rtol=1e-6)
    np.testing.assert_allclose(shaped_reward(r, None, None), [0.0, 10.0])


def test_delta_shaping_telescopes_along_an_episode():
    phi = np.random.default_rng(0).uniform(0, 1, 11)
    total = shaped_reward(np.zeros(10), phi[:-1], phi[1:]).sum()
    assert total == pytest.approx(10 * (phi[-1] - phi[0]), rel=1e-5)


def test_torch_and_numpy_agree_and_bad_shapes_fail():
    r, phi, nxt = torch.rand(5), torch.rand(5), torch.rand(5)
    out = shaped_reward(r, phi, nxt, ShapingConfig(intrinsic_scale=2.0, extrinsic_scale=1.0))
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), r.numpy() + 2 * (nxt.numpy() - phi.numpy()), rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        shaped_reward(np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="variant"):
        ShapingConfig("log")


def test_airl_composes_f_from_two_labels_per_frame():
    # labels (g, h): f(s, s') = g(s) + gamma*h(s') - h(s); R' = 10 R + c f
    r = np.array([0.0, 1.0])
    lab = np.array([[1.0, 2.0], [0.5, -1.0]])
    nxt = np.array([[9.0, 5.0], [9.0, 3.0]])
    cfg = ShapingConfig("airl", intrinsic_scale=1.0, gamma=0.9)
    np.testing.assert_allclose(shaped_reward(r, lab, nxt, cfg), [1 + 4.5 - 2, 10 + 0.5 + 2.7 + 1], rtol=1e-6)
    out = shaped_reward(torch.tensor(r, dtype=torch.float32), torch.tensor(lab), torch.tensor(nxt), cfg)
    np.testing.assert_allclose(out.numpy(), [3.5, 14.2], rtol=1e-6)
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        shaped_reward(r, lab[:, 0], nxt[:, 0], cfg)  # one label per frame is not enough for AIRL
