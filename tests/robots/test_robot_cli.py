"""`gcr robot ...` explains itself and turns bad input into one clear line."""

import socket
import subprocess
import sys

import pytest

from gcr.cli import build_parser, main


@pytest.mark.parametrize(
    "cmd", [["robot"], ["robot", "serve"], ["robot", "estop"], ["robot", "resume"], ["robot", "status"]]
)
def test_robot_commands_have_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args([*cmd, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "usage: gcr robot" in text and len(text) > 200


def test_serve_needs_exactly_one_arm(capsys):
    assert main(["robot", "serve"]) == 2
    assert "exactly one of --sim TASK" in capsys.readouterr().err
    assert main(["robot", "serve", "--backend", "no_such_module:Arm"]) == 2
    assert "cannot load it" in capsys.readouterr().err


def test_estop_of_an_unreachable_server_is_one_clear_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    res = subprocess.run(
        [sys.executable, "-m", "gcr.cli", "robot", "estop", address, "--timeout", "0.3"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "e-stop was NOT delivered" in res.stderr
    assert f"no robot server answered at {address}" in res.stderr and "gcr robot serve" in res.stderr


def test_estop_status_and_resume_against_a_live_server(serve, fake_arm, capsys):
    server = serve(fake_arm())
    assert main(["robot", "estop", server.address, "--reason", "test"]) == 0
    assert "is halted" in capsys.readouterr().out and server.status()["estops"] == 1
    assert main(["robot", "status", server.address]) == 0
    assert '"estopped": true' in capsys.readouterr().out
    assert main(["robot", "resume", server.address]) == 0
    assert "resumed" in capsys.readouterr().out and not server.status()["estopped"]
