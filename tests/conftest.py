import os

# Tests share two cores with whatever else runs: keep every library to one thread.
for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")
# torch.compile costs 15-30 s per agent on two cores: off for the suite (roles started by tests
# inherit it); tests/agents/test_speed.py asks for the compiled path explicitly.
os.environ.setdefault("GCR_COMPILE", "0")

# A harness that starts pytest in the background (`cmd &`, nohup) leaves SIGINT ignored, and an
# ignored signal stays ignored in every child: the Ctrl-C tests would then wait for nothing.
import signal  # noqa: E402

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
