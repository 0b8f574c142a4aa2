"""Role functions the runtime tests start as subprocesses (by file path: tests are not a package)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from gcr.messaging import HeartbeatSender
from gcr.messaging.stream_log import LogReceiver


def record_env(ctx, out: str, crash_first: bool = True, use_torch: bool = False) -> int:
    """Write the thread budget this process got; crash (exit 3) on the first incarnation."""
    info = {var: os.environ.get(var) for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "GCR_TORCH_THREADS")}
    info["incarnation"] = ctx.incarnation
    if use_torch and ctx.incarnation > 0:
        import torch

        info["torch_threads"] = torch.get_num_threads()
    with open(out, "a") as f:
        f.write(json.dumps(info) + "\n")
    if crash_first and ctx.incarnation == 0:
        sys.exit(3)
    while not ctx.wait(0.05):
        pass
    return 0


def beat(ctx, address: str, interval: float = 0.1) -> int:
    with HeartbeatSender(address, "beater", interval=interval, status=lambda: {"incarnation": ctx.incarnation}):
        while not ctx.wait(0.05):
            pass
    return 0


def _stored(out: Path) -> dict[str, tuple[str, int]]:
    """What earlier incarnations stored (``sender log seq`` lines): the receiver's resume state. Drops a torn
    last line."""
    if not out.exists():
        return {}
    text = out.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        out.write_text(text)
    resume: dict[str, tuple[str, int]] = {}
    for line in text.splitlines():
        sender, log_id, seq = line.split()
        if sender not in resume or resume[sender][0] != log_id or int(seq) > resume[sender][1]:
            resume[sender] = (log_id, int(seq))
    return resume


def receive(ctx, address: str, address_file: str, out: str, delay: float = 0.0, hold: str = "") -> int:
    """Store every item's (sender, log, seq) in ``out``, like a replay buffer whose checkpoint is the file.

    While the file ``hold`` exists it takes nothing more (and says so in ``hold.held``): what the sender
    logs meanwhile waits in its log, however fast or slow this machine is."""
    out_path, addr_path = Path(out), Path(address_file)
    if addr_path.exists():
        address = addr_path.read_text()  # a restart binds the port its predecessor had
    rx = LogReceiver(address, resume=_stored(out_path), maxsize=200, credit=64, reask_s=0.3)
    if not addr_path.exists():
        tmp = addr_path.with_suffix(".tmp")
        tmp.write_text(rx.address)
        tmp.rename(addr_path)
    with rx, open(out_path, "a") as f:
        while True:
            if hold and Path(hold).exists() and not ctx.should_stop():
                Path(hold + ".held").touch()
                ctx.wait(0.01)
                continue
            items = rx.recv_many(50, timeout=0.05)
            if not items:
                if ctx.should_stop():  # asked to stop: what was delivered is stored first
                    break
                continue
            f.write("".join(f"{d.sender} {d.log} {d.seq}\n" for d in items))
            f.flush()
            rx.keep({d.sender: (d.log, d.seq) for d in items})
            if delay:
                ctx.wait(delay)
    return 0


def fail(ctx, how: str) -> int:
    """Die the way ``how`` says: a GcrError (a cause a restart cannot fix) or a crash (one it may fix)."""
    from gcr.errors import GcrError

    if how == "gcr_error":
        raise GcrError("the robot server at tcp://127.0.0.1:1 stopped answering mid-episode")
    raise RuntimeError("a bug")
