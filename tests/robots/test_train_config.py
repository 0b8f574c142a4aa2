import pytest

from gcr.errors import GcrError
from gcr.experiments.train import TrainConfig


def test_env_robot_is_saved_in_config_json_and_checked(tmp_path):
    cfg = TrainConfig.preset("pick_cube", cpu=True, reward="sparse", agent="sac", env={"robot": "tcp://127.0.0.1:5710"})
    assert TrainConfig.load(cfg.save(tmp_path / "config.json")).env.robot == "tcp://127.0.0.1:5710"
    assert TrainConfig.preset("pick_cube").env.robot is None  # default: the in-process simulator
    cfg.env.robot = "127.0.0.1:5710"
    with pytest.raises(GcrError, match="not a ZeroMQ address"):
        cfg.validate()
