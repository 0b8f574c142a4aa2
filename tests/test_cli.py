"""The command line explains itself and turns bad input into one clear line, not a traceback."""

import json
import subprocess
import sys

import pytest

from gcr.cli import build_parser, main


def _run(*args):
    return subprocess.run([sys.executable, "-m", "gcr.cli", *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "cmd",
    [
        [],
        ["tasks"],
        ["collect"],
        ["quickstart"],
        ["dataset"],
        ["dataset", "info"],
        ["dataset", "export-video"],
        ["dataset", "import-videos"],
        ["dataset", "import-lerobot"],
        ["dataset", "export-lerobot"],
        ["reward"],
        ["reward", "train"],
        ["reward", "inspect"],
    ],
)
def test_every_command_has_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args([*cmd, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "usage: gcr" in text and len(text) > 200


def test_tasks_json(capsys):
    assert main(["tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["task"] for r in rows} >= {"pick_cube", "lift", "can", "square", "stack", "coffee"}
    by_task = {r["task"]: r for r in rows}
    assert by_task["coffee"]["steps"] == 800 and by_task["coffee"]["expert"]
    assert by_task["square"]["embodiments"] == "panda,iiwa"


def test_unknown_task_is_one_clear_line(tmp_path):
    res = _run("collect", "--task", "pick_cub", "--out", str(tmp_path / "x.hdf5"))
    assert res.returncode == 2
    assert "unknown task 'pick_cub'" in res.stderr and "pick_cube" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "x.hdf5").exists()


def test_existing_output_is_not_overwritten(tmp_path):
    out = tmp_path / "x.hdf5"
    out.write_bytes(b"keep me")
    res = _run("collect", "--task", "pick_cube", "--expert", "1", "--out", str(out))
    assert res.returncode == 2 and "--overwrite" in res.stderr
    assert out.read_bytes() == b"keep me"
