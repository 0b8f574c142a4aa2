"""The reward package has no import cycle: neither at module level nor hidden in a function."""

import ast
from pathlib import Path

import gcr.reward

PKG = Path(gcr.reward.__file__).parent


def _graph() -> dict[str, set[str]]:
    """module → the gcr.reward modules it imports anywhere in its source (top level or lazily)."""
    graph: dict[str, set[str]] = {}
    for f in PKG.glob("*.py"):
        mod = f"gcr.reward.{f.stem}"
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("gcr.reward."):
                deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("gcr.reward.")}
        graph[mod] = deps - {mod}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m, path):
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return [*path[path.index(d) :], d]
            if d not in state and (found := visit(d, [*path, d])):
                return found
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m, [m])):
            return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_reward_package_has_no_import_cycle():
    graph = _graph()
    assert "gcr.reward.methods" in graph and graph["gcr.reward.methods"] >= {
        "gcr.reward.train",
        "gcr.reward.baseline_trainer",
    }
    assert _cycle(graph) is None, f"import cycle in gcr.reward: {' -> '.join(_cycle(graph))}"


def test_one_registry_names_every_reward_method_and_its_checkpoint_format():
    from gcr.config import BASELINE_REWARDS
    from gcr.reward.baselines import FORMAT as BASELINE_FORMAT
    from gcr.reward.methods import METHODS
    from gcr.reward.model import FORMAT
    from gcr.reward.train import METHODS as TRAINABLE

    assert tuple(METHODS) == TRAINABLE == ("gcr", *BASELINE_REWARDS)
    assert {m.format for m in METHODS.values()} == {FORMAT, BASELINE_FORMAT}


def test_an_unknown_method_or_checkpoint_format_names_the_known_ones():
    import pytest

    from gcr.errors import GcrError
    from gcr.reward.methods import method, reward_model_from_parts

    with pytest.raises(GcrError, match="unknown reward method 'gial'; choose from gcr, r2r, gail, vice, airl"):
        method("gial")
    with pytest.raises(GcrError, match="not a gcr reward checkpoint.*gcr-reward-1.*gcr-irl-1"):
        reward_model_from_parts({"format": "other"}, {}, "x.safetensors")
