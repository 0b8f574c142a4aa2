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
