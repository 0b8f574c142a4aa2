"""Short names in load_classifier, next to "sim" and the module:Class form; typed options."""

import subprocess
import sys
from dataclasses import dataclass

import pytest

from gcr.errors import GcrError
from gcr.goals import PLUGINS
from gcr.goals.base import SimSuccess, load_classifier
from gcr.goals.common import options_to_config, parse_fractions


def test_short_names_and_the_old_forms():
    assert set(PLUGINS) == {"detector", "vlm", "classifier", "human"}
    assert isinstance(load_classifier("sim", "pick_cube"), SimSuccess)
    assert isinstance(load_classifier("gcr.runtime.roles.goal_classifier:SimSuccess", "pick_cube"), SimSuccess)
    with pytest.raises(GcrError, match="unknown goal classifier .detectr.*detector, vlm, classifier, human"):
        load_classifier("detectr", "pick_cube")


def test_a_plug_in_written_against_the_old_import_path_still_loads(tmp_path):
    plugin = tmp_path / "old_plugin.py"
    plugin.write_text(
        "from gcr.runtime.roles.goal_classifier import GoalClassifier\n"
        "class Always(GoalClassifier):\n"
        "    def classify(self, steps):\n"
        "        return [True for _ in steps]\n"
    )
    clf = load_classifier(f"{plugin}:Always", "pick_cube")
    assert clf.classify([{}, {}]) == [True, True]


def test_the_registry_imports_nothing_heavy():
    code = (
        "import sys, gcr.goals, gcr.runtime.roles.goal_classifier; "
        "print(any(m in sys.modules for m in ('transformers', 'requests')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr


@dataclass
class Opts:
    threshold: float = 0.5
    steps: int = 3
    strict: bool = True
    name: str | None = None


def test_options_are_typed_and_unknown_keys_named():
    cfg = options_to_config(Opts, {"threshold": "0.25", "steps": 7, "strict": "false", "name": 12}, "test")
    assert cfg == Opts(0.25, 7, False, "12")
    with pytest.raises(GcrError, match="unknown option.*thresold.*known: threshold, steps, strict, name"):
        options_to_config(Opts, {"thresold": 1}, "test")
    with pytest.raises(GcrError, match="steps='many': expected int"):
        options_to_config(Opts, {"steps": "many"}, "test")
    assert parse_fractions("0.1, 0.2,0.3,1", 4, "region") == (0.1, 0.2, 0.3, 1.0)
    assert parse_fractions([0, 0, 1, 1], 4, "region") == (0.0, 0.0, 1.0, 1.0)
    assert parse_fractions("[0,0.5,1,1]", 4, "region") == (0.0, 0.5, 1.0, 1.0)
    with pytest.raises(GcrError, match="region must be 4"):
        parse_fractions("0,0,2,1", 4, "region")


def test_goal_help_lists_every_option(capsys):
    import dataclasses

    from gcr.cli import build_parser
    from gcr.goals.classifier import LearnedGoalConfig
    from gcr.goals.detector import DetectorConfig
    from gcr.goals.vlm import VLMConfig

    with pytest.raises(SystemExit):
        build_parser().parse_args(["goal", "--help"])
    text = capsys.readouterr().out
    for name, cfg in (("detector", DetectorConfig), ("vlm", VLMConfig), ("classifier", LearnedGoalConfig)):
        block = text.split(f"  {name} ", 1)[1].split("\n  ", 2)
        listed = " ".join(block[:2]).split()
        assert all(f.name in " ".join(listed) for f in dataclasses.fields(cfg)), name
