"""``--set`` / spec ``set = [...]``: values typed from the dataclasses, mistakes named with the valid fields."""

from __future__ import annotations

import dataclasses

import pytest

from gcr.config import TrainConfig
from gcr.config_overrides import apply_overrides, parse_options
from gcr.errors import GcrError


def _cfg(*pairs: str) -> TrainConfig:
    return TrainConfig.preset("pick_cube", cpu=True).apply_overrides(pairs)


@pytest.mark.parametrize(
    "text,value",
    [
        ("true", True),
        ("Yes", True),
        ("on", True),
        ("1", True),
        ("false", False),
        ("no", False),
        ("OFF", False),
        ("0", False),
    ],
)
def test_bools(text, value):
    assert _cfg(f"env.realtime={text}").env.realtime is value


def test_numbers_strings_none_and_lists():
    cfg = _cfg(
        "learner.phi_max_lag=7",
        "reward_model.lr=1e-4",
        "reward_model.omega1=0",
        "budget.env_steps=20_000",
        "env.robot=tcp://10.0.0.5:5710",
        "reward_model.pretrained_kind=none",
        "budget.minutes=null",
        "env.agent_cameras=wrist, front",
        'env.reward_camera="wrist"',
        "seed=3",
        "videos=a.hdf5,b.hdf5",
    )
    assert cfg.learner.phi_max_lag == 7 and cfg.reward_model.lr == 1e-4 and cfg.budget.env_steps == 20_000
    # an integer for a float field stays an int, as JSON had it (a recorded cell's settings hash depends on it)
    assert cfg.reward_model.omega1 == 0 and type(cfg.reward_model.omega1) is int
    assert cfg.env.robot == "tcp://10.0.0.5:5710" and cfg.reward_model.pretrained_kind is None
    assert cfg.budget.minutes is None and cfg.env.agent_cameras == ("wrist", "front")
    assert cfg.env.reward_camera == "wrist" and cfg.seed == 3 and cfg.videos == ("a.hdf5", "b.hdf5")
    assert _cfg('env.agent_cameras=["front"]').env.agent_cameras == ("front",)
    assert _cfg("env.agent_cameras=").env.agent_cameras == ()
    assert _cfg("env.episode_length=40").env.episode_length == 40
    assert _cfg("env.episode_length=None").env.episode_length is None
    cfg = _cfg("task=123")  # a str field keeps digits as text (JSON would have made an int of it)
    assert cfg.task == "123"


def test_dicts_key_by_key_whole_and_sections():
    cfg = _cfg("runtime.threads.learner=2", "goal.options.threshold=0.5", "goal.options.camera=wrist")
    assert cfg.runtime.threads["learner"] == 2 and cfg.runtime.threads["actor"] == 1  # the others kept
    assert cfg.goal.options == {"threshold": 0.5, "camera": "wrist"}
    assert _cfg('runtime.threads={"actor": 2}').runtime.threads == {"actor": 2}  # a whole dict replaces
    cfg = _cfg('env={"image_size": 32, "realtime": "yes"}')  # a whole section: field by field, typed
    assert cfg.env.image_size == 32 and cfg.env.realtime is True and cfg.env.reward_camera == "front"


def test_sac_overrides_are_typed_from_sacconfig_and_merged():
    before = dict(_cfg().sac)
    cfg = _cfg("sac.num_critics=4", "sac.hidden_dims=32,32", "sac.backup_entropy=yes", "sac.shaping.variant=absolute")
    assert cfg.sac == {
        **before,
        "num_critics": 4,
        "hidden_dims": (32, 32),
        "backup_entropy": True,
        "shaping": {"variant": "absolute"},
    }
    assert list(cfg.sac)[: len(before)] == list(before)  # an existing key keeps its place
    assert _cfg('sac={"utd": 2}').sac == {**before, "utd": 2}
    assert _cfg("sac.hidden_dims=[64, 64]").sac_config().hidden_dims == (64, 64)
    assert _cfg("sac.shaping.variant=absolute").sac_config().shaping.variant == "absolute"


@pytest.mark.parametrize(
    "pair,words",
    [
        (
            "reward_modle.omega1=0",
            [
                "TrainConfig has no section or field 'reward_modle'",
                "did you mean reward_model?",
                "sections (SECTION.FIELD=VALUE): env, budget, sac",
                "top-level fields: task, reward, agent, seed",
            ],
        ),
        (
            "learner.phi_max_lagg=2",
            [
                "learner has no field 'phi_max_lagg'",
                "did you mean learner.phi_max_lag?",
                "its fields: start_after, weights_every",
            ],
        ),
        ("sac.num_critic=2", ["sac has no field 'num_critic'", "did you mean sac.num_critics?", "hidden_dims"]),
        ("env.zzz=1", ["env has no field 'zzz'; its fields: image_size, reward_camera"]),
        ("learner.phi_max_lag=two", ["learner.phi_max_lag takes an int, got 'two'"]),
        ("env.realtime=maybe", ["env.realtime takes a bool (true/false, yes/no, on/off, 1/0), got 'maybe'"]),
        ("budget.minutes=soon", ["budget.minutes takes a float or none, got 'soon'"]),
        ("reward_model.lr=inf", ["reward_model.lr takes a float or none, got 'inf'"]),
        ("sac.hidden_dims=32,wide", ["sac.hidden_dims takes a comma-separated list of ints, got '32,wide'"]),
        ("env.image_size.x=1", ["env.image_size is an int, not a section", "--set env.image_size=VALUE"]),
        ("runtime.threads=4", ["runtime.threads takes a JSON object, got '4'"]),
        ("env=32", ["env takes a JSON object"]),
        ("learner.phi_max_lag", ["expected KEY=VALUE, e.g. --set sac.num_critics=2"]),
        ("=3", ["expected KEY=VALUE"]),
        ("env..image_size=3", ["has an empty name"]),
    ],
)
def test_mistakes_name_the_field_its_type_and_the_valid_names(pair, words):
    with pytest.raises(GcrError) as e:
        _cfg(pair)
    msg = str(e.value)
    assert msg.startswith(f"--set {pair!r}: ")
    for w in words:
        assert w in msg, (w, msg)


def test_options_are_json_or_text_and_a_spec_names_itself():
    assert parse_options(["threshold=0.5", "camera=front", "path=a=b.pt", "labels=[1, 2]"], "--goal-option") == {
        "threshold": 0.5,
        "camera": "front",
        "path": "a=b.pt",
        "labels": [1, 2],
    }
    with pytest.raises(GcrError, match="--goal-option 'threshold': expected KEY=VALUE"):
        parse_options(["threshold"], "--goal-option")
    with pytest.raises(GcrError, match="spec.toml: set 'env.sizе=1': env has no field"):
        apply_overrides(TrainConfig(), ["env.sizе=1"], flag="spec.toml: set")


@dataclasses.dataclass
class _Inner:
    rate: float = 1.0


@dataclasses.dataclass
class _Outer:
    name: str = "a"
    inner: _Inner = dataclasses.field(default_factory=_Inner)
    pair: tuple[int, str] = (1, "x")
    maybe: _Inner | None = None
    unresolved: Undefined = None  # noqa: F821 - an annotation that does not resolve leaves only its field untyped


def test_any_dataclass():
    o = apply_overrides(_Outer(), ["inner.rate=2.5", "pair=3,y", "name=b", "unresolved=[1]"])
    assert o == _Outer(name="b", inner=_Inner(rate=2.5), pair=(3, "y"), unresolved=[1])
    assert apply_overrides(_Outer(), ["maybe.rate=3"]).maybe == _Inner(rate=3)
    assert apply_overrides(_Outer(maybe=_Inner()), ["maybe=none"]).maybe is None
    with pytest.raises(GcrError, match="pair takes"):
        apply_overrides(_Outer(), ["pair=1,2,3"])


@dataclasses.dataclass
class _Loose:
    extra: dict | None = None


def test_an_unset_optional_dict_takes_keys():
    assert apply_overrides(_Loose(), ["extra.a=1", "extra.b=x"]).extra == {"a": 1, "b": "x"}
