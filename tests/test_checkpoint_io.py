"""Atomic files, checkpoint folders + LATEST, and optimizer state that old checkpoints still load."""

import json

import numpy as np
import pytest
import torch

from gcr.checkpoint_io import CheckpointDir, atomic_path, load_optimizer, optimizer_tensors, write_text_atomic


def test_atomic_path_renames_on_success_and_leaves_the_old_file_on_error(tmp_path):
    target = tmp_path / "labels.npz"
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".npz" and tmp.name.startswith(".")  # np.savez keeps the name; globs skip it
        np.savez(tmp, a=np.arange(3))
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")
    with np.load(target) as z:
        np.testing.assert_array_equal(z["a"], np.arange(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.npz"]


def test_checkpoint_dir_points_latest_at_the_newest_whole_folder(tmp_path):
    ckpts = CheckpointDir(tmp_path, required=("state.json",))
    assert ckpts.latest() is None
    first = ckpts.write(1, lambda d: write_text_atomic(d / "state.json", "{}"))
    assert ckpts.latest() == first and first.name == "ckpt-000001" and CheckpointDir.index(first) == 1
    with pytest.raises(OSError):
        ckpts.write(2, lambda d: (d / "state.json").write_text("{}") and open(d / "missing" / "x", "w"))
    assert ckpts.latest() == first  # the failed write did not move LATEST
    second = ckpts.write(3, lambda d: write_text_atomic(d / "state.json", "{}"))
    assert ckpts.latest() == second and not first.exists() and (tmp_path / "LATEST").read_text() == "ckpt-000003"
    (second / "state.json").unlink()
    assert ckpts.latest() is None and CheckpointDir(tmp_path).latest() == second  # incomplete: not a checkpoint


def _adam_after_a_step():
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    net(torch.randn(4, 3)).sum().backward()
    opt.step()
    return net, opt


@pytest.mark.parametrize("prefix", ["", "optim.critic."])  # the reward trainer's keys, the agent's keys
def test_optimizer_state_round_trips_under_both_key_schemes(prefix):
    _, opt = _adam_after_a_step()
    tensors, meta = optimizer_tensors(opt, prefix)
    assert set(tensors) == {f"{prefix}{i}.{k}" for i in (0, 1) for k in ("step", "exp_avg", "exp_avg_sq")}
    meta = json.loads(json.dumps(meta))  # it is written as JSON
    _, fresh = _adam_after_a_step()
    for st in fresh.state.values():
        st["exp_avg"].zero_()
    other = {"actor.0.weight": torch.ones(1)} if prefix else {}  # an agent file holds its weights too
    load_optimizer(fresh, {**tensors, **other}, meta, prefix)
    for a, b in zip(opt.state.values(), fresh.state.values()):
        for k in ("step", "exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(a[k], b[k])


def test_an_agent_checkpoint_in_the_old_layout_loads(tmp_path):
    """Agents wrote ``optim.NAME.PID.KEY`` tensors and per-optimizer param groups, no scalars entry."""
    _, opt = _adam_after_a_step()
    sd = opt.state_dict()
    old = {f"optim.actor.{pid}.{k}": torch.as_tensor(v) for pid, st in sd["state"].items() for k, v in st.items()}
    _, fresh = _adam_after_a_step()
    load_optimizer(fresh, old, {"param_groups": sd["param_groups"], "scalars": None}, "optim.actor.")
    torch.testing.assert_close(fresh.state_dict()["state"][0]["exp_avg"], sd["state"][0]["exp_avg"])
