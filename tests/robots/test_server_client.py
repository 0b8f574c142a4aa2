import os
import signal
import socket
import threading
import time

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.robots import (
    EStopped,
    RobotClient,
    RobotClientConfig,
    RobotEnv,
    RobotError,
    RobotUnreachable,
    SafetyLimits,
    SimBackend,
)


def _env(server, transport, **cfg):
    return RobotEnv(server.address, transport=transport, config=RobotClientConfig(**cfg))


def test_sim_server_gives_the_in_process_envs_observations_and_rewards(serve, transport):
    from gcr.envs import make

    server = serve(SimBackend("pick_cube", image_size=32, cameras=("front",), seed=99))
    remote = RobotEnv(
        server.address,
        task="pick_cube",
        image_size=32,
        cameras=("front",),
        seed=5,
        episode_length=4,
        transport=transport,
    )
    local = make("pick_cube", image_size=32, cameras=("front",), seed=5, episode_length=4)
    try:
        assert remote.observation_space == local.observation_space and remote.action_space == local.action_space
        assert remote.episode_length == 4 and remote.control_hz == local.control_hz
        rng = np.random.default_rng(0)
        for _episode in range(2):  # the second reset has no seed: both continue their RNG
            (o1, i1), (o2, i2) = remote.reset(), local.reset()
            assert set(i2) <= set(i1) and i1["sim_success"] is False
            for _ in range(4):
                a = rng.uniform(-1, 1, 4).astype(np.float32)
                o1, r1, te1, tr1, i1 = remote.step(a)
                o2, r2, te2, tr2, i2 = local.step(a)
                assert np.array_equal(o1["images"]["front"], o2["images"]["front"])
                assert np.array_equal(o1["proprio"], o2["proprio"])
                assert np.array_equal(o1["privileged"], o2["privileged"])
                assert (r1, te1, tr1, i1["success"], i1["t"]) == (r2, te2, tr2, i2["success"], i2["t"])
                assert o1["proprio"].flags.writeable  # like the in-process env's arrays
            assert tr1 and i1["t"] == 4
            with pytest.raises(GcrError, match="reset"):
                remote.step(a)
        assert server.status()["acts"] == 8 and server.status()["resets"] == 2
    finally:
        remote.close()
        local.close()


def test_a_server_that_does_not_fit_the_run_is_named(serve, transport):
    server = serve(SimBackend("pick_cube", image_size=32, cameras=("front",)))
    with pytest.raises(GcrError, match=r"32 px.*--image-size 48.*not \['wrist'\]"):
        RobotEnv(server.address, task="pick_cube", image_size=48, cameras=("front", "wrist"), transport=transport)
    with pytest.raises(GcrError, match="serves task 'pick_cube', not 'lift'"):
        RobotEnv(server.address, task="lift", transport=transport)
    # A state-only run asks for no camera, so the image size it was configured with does not matter.
    env = RobotEnv(server.address, task="pick_cube", image_size=48, cameras=(), transport=transport)
    assert env.cameras == ()
    env.close()


def test_real_arm_info_has_no_sim_success_and_clips_are_counted_on_both_sides(serve, transport, fake_arm):
    arm = fake_arm()
    server = serve(arm, safety=SafetyLimits(max_action=0.5, workspace_low=(0, -1, 0.17), workspace_high=(1, 1, 1)))
    box = {"workspace_low": (0, -1, 0), "workspace_high": (1, 1, 1)}
    env = _env(server, transport, safety=SafetyLimits(max_action=0.8, **box))
    try:
        assert env.client.request("observe")["obs"]["proprio"].shape == (3,)  # observe without moving
        obs, info = env.reset()
        assert np.allclose(env._ee_pos, [0.4, 0.0, 0.2])  # the client's box needs the position
        assert info["sim_success"] is None and info["success"] is False and obs["privileged"].shape == (0,)
        _, reward, _, _, info = env.step(np.array([1.0, 0.0, -1.0, 1.0]))  # z 0.2 - 0.05 → box floor 0.17
        assert reward == 0.0 and info["safety"]["action_clips"] == 1  # the client's 0.8
        assert np.allclose(arm.actions[-1], [0.5, 0.0, -0.3, 1.0])  # the server's 0.5, then the floor
        assert arm.pos[2] == pytest.approx(0.17)
        st = server.status()
        assert st["action_clips"] == 1 and st["workspace_clips"] == 1
    finally:
        env.close()


def test_late_answers_are_counted_not_fatal(serve, transport, fake_arm):
    server = serve(fake_arm(act_s=0.06, control_hz=100.0))  # deadline 2 periods = 20 ms
    env = _env(server, transport)
    try:
        env.reset()
        _, _, _, _, info = env.step(np.zeros(4))
        assert info["late"] and info["safety"]["late"] == 1 and server.status()["late"] == 1
    finally:
        env.close()


def test_estop_halts_raises_and_resume_continues_the_episode(serve, transport, fake_arm):
    arm = fake_arm()
    server = serve(arm)
    env = _env(server, transport, on_estop="raise")
    try:
        env.reset()
        env.step(np.zeros(4))
        RobotClient(server.address, transport=transport).estop("test")
        assert arm.calls[-1] == "stop" and server.status()["estopped"]
        with pytest.raises(EStopped, match="resume"):
            env.step(np.full(4, 0.5))
        assert len(arm.actions) == 1 and env.t == 1  # nothing moved, nothing counted
        env.resume()
        _, _, _, _, info = env.step(np.full(4, 0.5))
        assert info["t"] == 2 and len(arm.actions) == 2 and server.status()["refused_estopped"] == 1
    finally:
        env.close()


def test_estop_makes_a_waiting_client_block_until_resume(serve, transport, fake_arm):
    from gcr.cli import main

    arm = fake_arm()
    server = serve(arm)
    env = _env(server, transport, on_estop="wait", estop_poll_s=0.05)
    try:
        env.reset()
        assert main(["robot", "estop", server.address]) == 0
        threading.Timer(0.4, lambda: main(["robot", "resume", server.address])).start()
        t0 = time.monotonic()
        _, _, _, _, info = env.step(np.full(4, 0.5))
        assert time.monotonic() - t0 >= 0.35 and info["t"] == 1 and info["safety"]["estop_waits"] == 1
        assert len(arm.actions) == 1 and server.status()["resumes"] == 1
    finally:
        env.close()


def test_watchdog_halts_the_arm_when_commands_stop(serve, transport, fake_arm):
    arm = fake_arm()
    server = serve(arm, watchdog_s=0.2)
    env = _env(server, transport)
    try:
        env.reset()
        env.step(np.zeros(4))
        time.sleep(0.1)
        assert "stop" not in arm.calls  # still within the watchdog period
        time.sleep(0.4)
        assert arm.calls.count("stop") == 1 and server.status()["watchdog_stops"] == 1  # once, not every tick
        env.step(np.zeros(4))  # a new command re-arms it
        time.sleep(0.5)
        assert server.status()["watchdog_stops"] == 2
    finally:
        env.close()


def test_a_backend_failure_halts_the_arm_and_is_a_clear_error(serve, transport, fake_arm):
    arm = fake_arm(fail_on_act=True)
    server = serve(arm)
    env = _env(server, transport)
    try:
        env.reset()
        with pytest.raises(RobotError, match="controller fault"):
            env.step(np.zeros(4))
        assert arm.calls[-1] == "stop" and server.status()["backend_errors"] == 1
    finally:
        env.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_server_is_a_quick_clear_error(transport):
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(RobotUnreachable, match=rf"{address}.*gcr robot serve --sim TASK --bind {address}"):
        RobotEnv(address, transport=transport, config=RobotClientConfig(connect_timeout_s=0.5))
    assert time.monotonic() - t0 < 3.0


def test_server_killed_mid_episode_is_a_clear_error(transport, sim_server):
    proc, address = sim_server("--sim", "pick_cube", "--image-size", 16, "--cameras", "front")
    try:
        env = RobotEnv(address, image_size=16, transport=transport, config=RobotClientConfig(timeout_s=2.0))
        env.reset(seed=0)
        env.step(np.zeros(4))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
        t0 = time.monotonic()
        with pytest.raises(RobotError, match=r"stopped answering mid-episode \(step 2 of 100\).*Did it die"):
            env.step(np.zeros(4))
        assert time.monotonic() - t0 < 5.0
        assert env.t == 1
    finally:
        env.client.close()


def test_estop_is_answered_during_a_long_reset_and_the_reset_is_redone_after_resume(serve, transport, fake_arm):
    arm = fake_arm(reset_s=2.0)  # long, so that "not queued behind it" has a margin on a loaded machine
    server = serve(arm)
    env = _env(server, transport, on_estop="wait", estop_poll_s=0.05)
    try:
        env.reset()  # uninterrupted: 2 s
        assert arm.calls == ["reset:home"]
        estop = RobotClient(server.address, transport=transport)
        done = []
        worker = threading.Thread(target=lambda: done.append(env.reset()))
        worker.start()
        time.sleep(0.15)
        t0 = time.monotonic()
        estop.estop("during reset")
        assert time.monotonic() - t0 < 1.0  # not queued behind the reset (1.85 s of it were left)
        time.sleep(0.2)
        assert "reset interrupted" in arm.calls and not done  # the client waits for resume
        estop.resume()
        worker.join(5)
        assert done and arm.calls.count("reset:home") == 3 and server.status()["resets"] == 2
        assert env.counters["estop_waits"] == 1
        estop.close()
    finally:
        env.close()


def test_a_request_the_client_gave_up_on_is_not_executed(serve, transport, fake_arm):
    arm = fake_arm(act_s=0.8)
    server = serve(arm)
    env = _env(server, transport, timeout_s=0.3)
    try:
        env.reset()
        with pytest.raises(RobotError, match="stopped answering"):
            env.step(np.zeros(4))  # takes 0.8 s: the client gives up at 0.3 s
        env._needs_reset = False
        with pytest.raises(RobotError):
            env.step(np.zeros(4))  # queued behind the slow one, past its ttl by the time the worker gets to it
        time.sleep(1.0)
        assert len(arm.actions) == 1 and server.status()["expired"] == 1
    finally:
        env.close()


def test_bad_requests_are_refused_counted_and_halt_the_arm(serve, transport, fake_arm):
    from gcr.messaging.errors import RemoteError
    from gcr.messaging.reqrep import RequestClient

    arm = fake_arm()
    server = serve(arm)
    raw = RequestClient(server.address, transport=transport, timeout=3.0)
    try:
        with pytest.raises(RemoteError, match="finite action of shape"):
            raw.request("act", {"action": np.array([np.nan, 0, 0, 0])})
        with pytest.raises(RemoteError, match="unknown robot request 'teleport'"):
            raw.request("teleport", {})
        assert arm.actions == [] and arm.calls == ["stop"] and server.status()["bad_requests"] == 2
    finally:
        raw.close()


def test_malformed_numbers_never_kill_the_server(serve, transport, fake_arm):
    from gcr.messaging.errors import RemoteError
    from gcr.messaging.reqrep import RequestClient

    arm = fake_arm()
    server = serve(arm)
    raw = RequestClient(server.address, transport=transport, timeout=3.0)
    try:
        for kind, body in [
            ("act", {"action": np.zeros(4), "ttl_s": "soon"}),
            ("act", {"action": np.zeros(4), "deadline_s": "x"}),
            ("reset", {"seed": "7"}),
            ("reset", {"mode": "teleport"}),
        ]:
            try:
                raw.request(kind, body)
            except RemoteError:
                pass
        assert server.status()["bad_requests"] == 3  # the ttl of "soon" is ignored: that act ran
        assert raw.request("observe").body["obs"]["proprio"].shape == (3,)  # still serving
    finally:
        raw.close()
