import pytest

from gcr.config import TrainConfig
from gcr.errors import GcrError


def test_env_robot_is_saved_in_config_json_and_checked(tmp_path):
    cfg = TrainConfig.preset("pick_cube", cpu=True, reward="sparse", agent="sac", env={"robot": "tcp://127.0.0.1:5710"})
    assert TrainConfig.load(cfg.save(tmp_path / "config.json")).env.robot == "tcp://127.0.0.1:5710"
    assert TrainConfig.preset("pick_cube").env.robot is None  # default: the in-process simulator
    cfg.env.robot = "127.0.0.1:5710"
    with pytest.raises(GcrError, match="not a ZeroMQ address"):
        cfg.validate()


def test_a_run_through_a_robot_takes_its_sizes_from_the_server_and_fails_early_without_one(tmp_path, serve, fake_arm):
    from gcr.robots import RobotUnreachable
    from gcr.runtime.run import create_run

    server = serve(fake_arm())  # task "fake": 4 actions, 3-d proprio, no object state
    cfg = TrainConfig.preset("pick_cube", cpu=True, reward="sparse", agent="sac", env={"robot": server.address})
    with pytest.raises(GcrError, match="serves task 'fake', but this run trains 'pick_cube'"):
        create_run(tmp_path / "a", cfg)
    from gcr.robots.client import robot_dims

    assert robot_dims(server.address, "fake") == {"action": 4, "proprio": 3, "privileged": 0}
    server.close()
    cfg = TrainConfig.preset("pick_cube", cpu=True, reward="sparse", agent="sac", env={"robot": server.address})
    with pytest.raises(RobotUnreachable, match="gcr robot serve"):
        create_run(tmp_path / "b", cfg)
