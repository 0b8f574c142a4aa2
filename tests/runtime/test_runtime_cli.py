"""gcr train / serve / keys / report / eval: help, config resolution and refusals."""

import json

import pytest

from gcr.cli import build_parser, main


@pytest.mark.parametrize("cmd", [["train"], ["serve"], ["keys"], ["report"], ["eval"]])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args([*cmd, "--help"])
    assert e.value.code == 0 and "usage: gcr" in capsys.readouterr().out


def test_print_config_resolves_presets_and_overrides(capsys, tmp_path):
    demos = tmp_path / "d.hdf5"
    demos.write_bytes(b"")
    assert (
        main(
            [
                "train",
                "--task",
                "pick_cube",
                "--reward",
                "gcr-ic",
                "--agent",
                "rlpd",
                "--demos",
                str(demos),
                "--cpu",
                "--env-steps",
                "500",
                "--set",
                "sac.num_critics=4",
                "--set",
                "learner.phi_max_lag=2",
                "--goal-option",
                "threshold=0.5",
                "--print-config",
            ]
        )
        == 0
    )
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["reward"] == "gcr-ic" and cfg["budget"]["env_steps"] == 500 and cfg["sac"]["num_critics"] == 4
    assert cfg["learner"]["phi_max_lag"] == 2 and cfg["env"]["image_size"] == 48
    assert cfg["goal"]["options"] == {"threshold": 0.5}


def test_keys_and_serve_refuses_to_clobber_state(tmp_path, capsys):
    assert main(["keys", str(tmp_path / "keys"), "--clients", "robot,gpu"]) == 0
    assert {p.name for p in (tmp_path / "keys").iterdir()} >= {
        "server.key",
        "server.key_secret",
        "robot.key",
        "gpu.key_secret",
        "authorized_clients",
    }
    from gcr.config import TrainConfig

    run = tmp_path / "run"
    (run / "learner").mkdir(parents=True)
    TrainConfig.preset("pick_cube", cpu=True, agent="sac", reward="sparse").save(run / "config.json")
    (run / "learner" / "LATEST").write_text("ckpt-000001")
    assert main(["serve", "learner", "--run", str(run)]) == 2
    assert "--rejoin" in capsys.readouterr().err
    assert (
        main(["serve", "actor", "--run", str(run), "--host", "10.1.2.3", "--base-port", "7000", "--print-addresses"])
        == 0
    )
    addr = json.loads(capsys.readouterr().out)
    assert addr["transitions"] == {"host": "10.1.2.3", "port": 7000, "bind_host": None}


def test_resume_of_a_missing_run_is_one_clear_line(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path / "nope")]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_train_with_a_missing_goal_classifier_fails_before_any_role_starts(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--task", "pick_cube", "--reward", "sparse", "--agent", "sac", "--cpu", "--run", str(run)]
    assert main([*args, "--env-steps", "10", "--goal-classifier", "no_such_pkg.mod:Detector"]) == 2
    err = capsys.readouterr().err
    assert "no module named 'no_such_pkg.mod'" in err and "Traceback" not in err
    assert not (run / "logs").exists() or not list((run / "logs").iterdir())  # no role was spawned
