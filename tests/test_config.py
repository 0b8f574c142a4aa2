"""TrainConfig: presets, validation, JSON round trip, derived settings per reward and agent."""

import dataclasses
import json

import pytest

from gcr.config import (
    BASELINE_REWARDS,
    REWARD_SETTINGS,
    REWARDS,
    ROLES,
    RewardSettings,
    TrainConfig,
)
from gcr.errors import GcrError


def test_paper_and_cpu_presets():
    paper = TrainConfig.preset("pick_cube")
    assert paper.env.image_size == 84 and paper.sac_config().num_critics == 10 and paper.sac_config().utd == 4
    assert paper.sac_config().discount == 0.96 and paper.reward_model.negative_capacity == 20_000
    cpu = TrainConfig.preset("pick_cube", cpu=True)
    assert cpu.env.image_size == 48 and cpu.sac_config().num_critics == 10 and cpu.sac_config().batch_size == 128
    assert all(n == 1 for n in cpu.runtime.threads.values()) and set(cpu.runtime.threads) == set(ROLES)
    assert cpu.runtime.nice["actor"] == 0 and min(cpu.runtime.nice[r] for r in ROLES if r.startswith("reward")) > 0


@pytest.mark.parametrize(
    "reward, contrastive, variant, online, negatives",
    [
        ("gcr", "sc", "delta", True, True),
        ("gcr-abs", "sc", "absolute", True, True),
        ("gcr-ic", "ic", "delta", True, True),
        ("vip-frozen", "none", "delta", False, False),
        ("vip-online", "none", "delta", True, False),
    ],
)
def test_reward_choices(reward, contrastive, variant, online, negatives):
    cfg = TrainConfig.preset("pick_cube", reward=reward)
    assert cfg.reward_train_config().loss.contrastive == contrastive
    assert cfg.sac_config().shaping.variant == variant and cfg.sac_config().reward == "shaped"
    assert cfg.trains_reward_online is online and cfg.sends_negatives is negatives
    assert cfg.roles == ROLES and "front" in cfg.env_cameras()


def test_reward_settings_by_name():
    """Every learned reward has settings; the baselines train online on all frames, without negatives."""
    assert set(REWARD_SETTINGS) == set(REWARDS) - {"sparse"}
    assert TrainConfig(reward="sparse").reward_settings == RewardSettings("none", "delta", False, False)
    for name in BASELINE_REWARDS:
        s = TrainConfig(reward=name).reward_settings
        assert s.online and not s.negatives and s.shaping in ("absolute", "airl")
    assert TrainConfig(reward="airl").label_dim == 2 and TrainConfig(reward="gail").label_dim == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        REWARD_SETTINGS["gcr"].online = False


def test_sparse_runs_three_roles_and_drq_sees_pixels():
    cfg = TrainConfig.preset("pick_cube", reward="sparse", agent="drq")
    assert cfg.roles == ("goal_classifier", "learner", "actor") and cfg.sac_config().reward == "sparse"
    assert cfg.sac_config().observation == "pixels" and cfg.obs_spec().cameras == ("front", "wrist")
    assert set(REWARDS) >= {"sparse", "gcr"}


def test_json_round_trip_and_update(tmp_path):
    cfg = TrainConfig.preset(
        "pick_cube", cpu=True, seed=3, videos=("a.hdf5",), sac={"utd": 2}, learner={"phi_max_lag": 1}
    )
    cfg.save(tmp_path / "config.json")
    back = TrainConfig.load(tmp_path)
    assert back == cfg and back.videos == ("a.hdf5",) and back.sac_config().utd == 2
    with pytest.raises(GcrError, match="unknown learner setting"):
        cfg.update(learner={"nope": 1})


def test_a_run_saved_before_a_setting_existed_resumes_as_it_ran(tmp_path):
    """config.json files written before ``reward_model.pace_from`` / ``bf16`` load with what those runs did
    (paced from env step 0, fp32), not with the new defaults; a bad pace origin is refused by name."""
    cfg = TrainConfig.preset("pick_cube", cpu=True)
    assert (cfg.reward_model.pace_from, cfg.reward_model.bf16) == ("online", None)
    d = cfg.to_dict()
    del d["reward_model"]["pace_from"], d["reward_model"]["bf16"]
    (tmp_path / "config.json").write_text(json.dumps(d))
    old = TrainConfig.load(tmp_path)
    assert (old.reward_model.pace_from, old.reward_model.bf16) == ("start", False)
    assert old.reward_train_config().bf16 is False
    with pytest.raises(GcrError, match="pace_from 'later' is not one of online, start"):
        TrainConfig.preset("pick_cube", cpu=True, reward_model={"pace_from": "later"}).validate(check_files=False)


def test_a_run_saved_with_a_setting_since_removed_loads_without_it(tmp_path):
    """The learner's write-ahead log and the actor's outbox gave way to the actor's log: a config.json that still
    has their settings loads (they are dropped), and a new run that sets one is refused by name."""
    d = TrainConfig.preset("pick_cube", cpu=True).to_dict()
    d["learner"]["wal_fsync_s"], d["actor"]["outbox_size"] = 0.5, 100
    (tmp_path / "config.json").write_text(json.dumps(d))
    old = TrainConfig.load(tmp_path)
    assert not hasattr(old.learner, "wal_fsync_s") and old.actor.log_fsync_s == 2.0
    with pytest.raises(GcrError, match="outbox_size"):
        TrainConfig.preset("pick_cube", cpu=True).apply_overrides(["actor.outbox_size=5"])


def test_validation_names_the_fix(tmp_path):
    with pytest.raises(GcrError, match="rlpd needs demonstrations"):
        TrainConfig.preset("pick_cube", agent="rlpd").validate()
    with pytest.raises(GcrError, match="does not exist"):
        TrainConfig.preset("pick_cube", agent="sac", videos=(str(tmp_path / "missing.hdf5"),)).validate()
    with pytest.raises(GcrError, match="unknown task"):
        TrainConfig.preset("pick_cub")
    with pytest.raises(GcrError, match="neither env_steps nor minutes"):
        TrainConfig.preset("pick_cube", agent="sac", reward="sparse", budget={"env_steps": None}).validate()


@pytest.mark.parametrize(
    "classifier, options, cams",
    [
        ("sim", {}, ()),
        ("human", {}, ()),
        ("vlm", {}, ("front",)),
        ("detector", {"camera": "wrist"}, ("wrist",)),
        ("my_pkg.goal:Drawer", {"camera": "wrist"}, ("wrist",)),
        ("my_pkg.goal:Drawer", {}, ()),
    ],
)
def test_the_actor_renders_the_camera_a_vision_goal_classifier_looks_at(classifier, options, cams):
    cfg = TrainConfig.preset(
        "pick_cube", cpu=True, reward="sparse", agent="sac", goal={"classifier": classifier, "options": options}
    )
    assert cfg.env_cameras() == cams  # a state-based sparse run renders nothing else
