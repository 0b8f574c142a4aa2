import numpy as np

from gcr.robots import RobotClientConfig, RobotEnv
from gcr.robots.real_arm_template import ACTION_SCALE_M, HOME_POSITION, MyArm


def test_the_template_serves_and_holds_each_action_for_a_control_period(serve, transport):
    server = serve(MyArm())
    env = RobotEnv(server.address, transport=transport, config=RobotClientConfig(reset_offset_m=0.01))
    try:
        obs, info = env.reset(seed=1)
        assert info["sim_success"] is None and obs["images"]["front"].shape == (84, 84, 3)
        start = obs["proprio"][:3].copy()
        assert np.all(np.abs(start - HOME_POSITION) <= 0.01 + 1e-6)
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0, 0.0, -1.0]))
        assert np.allclose(obs["proprio"][:3] - start, [ACTION_SCALE_M, 0, 0], atol=1e-6) and reward == 0.0
        assert not (terminated or truncated) and env.observation_space.contains(obs)
    finally:
        env.close()
