"""What makes the learner fast, each with a fallback: bf16 matmuls, torch.compile, fused Adam, the allocator.

Measured on this project's 2-core CPU (``benchmarks/agents.py``): a UTD-4 update of state SAC
at the paper's settings is a few GFLOP of small GEMMs plus a dozen elementwise passes over
(10 critics × 256 × 256) activations, so it is bound by memory traffic and per-op overhead
as much as by arithmetic. The levers, each optional:

* **bf16** autocast on the matmuls (and convs) where the hardware has bf16 units (AMX or
  AVX-512-BF16 CPUs, CUDA): the GEMMs run several times faster and activations are half the
  bytes. Parameters, optimiser state, losses and LayerNorm statistics stay fp32.
* **torch.compile** of the critic and actor losses (forward and backward): fuses the
  LayerNorm → tanh chains into fewer passes. It needs a C++ compiler on CPU; if compiling
  fails the agent warns once, naming the cause, and runs eager in fp32.
* **oneDNN fp32 GEMMs** for the critic ensemble where bf16 is off: torch's CPU matmuls call MKL,
  which takes a slower code path on AMD CPUs; oneDNN's fp32 GEMM (the library torch ships for its
  bf16 matmuls) runs the same products about twice as fast there (``benchmarks/onednn_gemm.py``).
* **fused Adam** (one kernel for all parameters) where torch has it for the device.
* **the allocator**: glibc returns the large activation buffers to the OS after every step and
  page-faults them back on the next; raising its mmap/trim thresholds keeps them.

``GCR_COMPILE=0`` in the environment turns compiling off everywhere (the test suite does).
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import platform
import warnings

import torch

log = logging.getLogger(__name__)


class SpeedFallbackWarning(RuntimeWarning):
    """A fast path (compile, bf16) was not available and the agent fell back to eager fp32."""


def bf16_support(device: torch.device) -> tuple[bool, str]:
    """(True, "") where bf16 matmuls are fast on ``device``, else (False, why)."""
    if device.type == "cuda":
        if torch.cuda.is_bf16_supported():
            return True, ""
        return False, f"{torch.cuda.get_device_name(device)} has no bf16 support"
    if device.type != "cpu":
        return False, f"no bf16 fast path known for device {device}"
    try:
        if torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported():
            return True, ""
    except AttributeError:  # an older torch without the probes
        return False, f"torch {torch.__version__} cannot tell whether this CPU has bf16 units"
    return False, f"this CPU ({platform.processor() or platform.machine()}) has neither AMX nor AVX-512-BF16"


def resolve_bf16(setting: bool | None, device: torch.device) -> bool:
    """None: bf16 where it is fast; True: bf16, or fp32 with a warning where it is not supported."""
    ok, why = bf16_support(device)
    if setting is None:
        return ok
    if setting and not ok:
        warnings.warn(f"bf16 was asked for but {why}; using fp32", SpeedFallbackWarning, stacklevel=3)
        return False
    return bool(setting)


def onednn_support(device: torch.device) -> tuple[bool, str]:
    """(True, "") where this torch can run fp32 GEMMs through oneDNN on ``device``, else (False, why)."""
    if device.type != "cpu":
        return False, f"oneDNN GEMMs are a CPU path, not for {device}"
    if not torch.backends.mkldnn.is_available() or not hasattr(torch.ops.mkldnn, "_linear_pointwise"):
        return False, f"torch {torch.__version__} was built without oneDNN (mkldnn)"
    return True, ""


def resolve_onednn(setting: bool | None, device: torch.device, bf16: bool) -> bool:
    """None: oneDNN for the fp32 critic GEMMs on a CPU (bf16 runs through oneDNN already); True: oneDNN, or
    torch's own matmuls with a warning where it is not available."""
    ok, why = onednn_support(device)
    if setting is None:
        return ok and not bf16
    if setting and not ok:
        msg = f"oneDNN GEMMs were asked for but {why}; using torch's matmuls"
        warnings.warn(msg, SpeedFallbackWarning, stacklevel=3)
        return False
    return bool(setting)


@torch.library.custom_op("gcr::onednn_bmm", mutates_args=())
def onednn_bmm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a`` (E, M, K) @ ``b`` (E, K, N) in fp32 through oneDNN, one member at a time.

    oneDNN reads transposed and broadcast views at full speed, so neither the backward's
    transposes nor a shared input expanded over the members are ever copied. A custom op, so that
    torch.compile calls it as it is (inductor's own oneDNN lowering wants constant weights).
    """
    linear = torch.ops.mkldnn._linear_pointwise  # x @ w.T (+ bias)
    return torch.stack([linear(_strided(a[i]), _strided(b[i].t()), None, "none", [], "") for i in range(a.shape[0])])


def _strided(m: torch.Tensor) -> torch.Tensor:
    """``m`` if it is a row- or column-major matrix, else a contiguous copy: oneDNN takes any other layout
    (a broadcast gradient, all strides 0) to a reference kernel thousands of times slower."""
    rows, cols = m.shape
    if (m.stride(1) == 1 and m.stride(0) >= cols) or (m.stride(0) == 1 and m.stride(1) >= rows):
        return m
    return m.contiguous()


@onednn_bmm.register_fake
def _onednn_bmm_shape(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a.new_empty((a.shape[0], a.shape[1], b.shape[2]))


def _onednn_bmm_setup(ctx, inputs, output) -> None:
    ctx.save_for_backward(*inputs)


def _onednn_bmm_backward(ctx, grad: torch.Tensor):
    a, b = ctx.saved_tensors
    grad_a = onednn_bmm(grad, b.transpose(1, 2)) if ctx.needs_input_grad[0] else None
    grad_b = onednn_bmm(a.transpose(1, 2), grad) if ctx.needs_input_grad[1] else None
    return grad_a, grad_b


torch.library.register_autograd("gcr::onednn_bmm", _onednn_bmm_backward, setup_context=_onednn_bmm_setup)


def compile_wanted(setting: bool | None) -> bool:
    """None: compile unless ``GCR_COMPILE=0``; an explicit True/False wins over the environment."""
    if setting is not None:
        return bool(setting)
    return os.environ.get("GCR_COMPILE", "1") not in ("0", "false", "no", "off")


class MaybeCompiled:
    """``fn`` compiled with torch.compile on first use (``enabled``; else ``fn`` eagerly); if compiling
    fails, ``fallback`` (eager fp32) for good.

    The failure is reported once, as a :class:`SpeedFallbackWarning` naming the cause, and
    ``on_fallback`` is told so the owner can switch its other paths (e.g. bf16) off too.
    """

    def __init__(self, fn, fallback, name: str, enabled: bool, on_fallback=None):
        self.fn, self.fallback, self.name, self.on_fallback = fn, fallback, name, on_fallback
        self.compiled = None
        self.failed: str | None = None
        self.enabled = enabled

    def __call__(self, *args):
        if self.failed:
            return self.fallback(*args)
        if not self.enabled:
            return self.fn(*args)  # compiling is off: the same function, eagerly
        if self.compiled is None:
            # CUDA graphs ("reduce-overhead") where there is a GPU: the step is many small kernels.
            cuda = any(isinstance(a, torch.Tensor) and a.is_cuda for a in args)
            self.compiled = torch.compile(self.fn, dynamic=False, mode="reduce-overhead" if cuda else None)
        try:
            return self.compiled(*args)
        except Exception as e:  # noqa: BLE001 - any compiler problem: run eager instead
            self.failed = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:300] if str(e).strip() else ''}"
            warnings.warn(
                f"torch.compile of the {self.name} failed ({self.failed}); running it eagerly in fp32 "
                "(set compile=False to skip trying)",
                SpeedFallbackWarning,
                stacklevel=2,
            )
            if self.on_fallback is not None:
                self.on_fallback(self.failed)
            return self.fallback(*args)


def adam(params, lr: float, device: torch.device, fused: bool = True) -> torch.optim.Adam:
    """Adam as one fused kernel where this torch has it for ``device``, else the foreach form."""
    params = list(params)
    if fused:
        try:
            return torch.optim.Adam(params, lr=lr, fused=True)
        except (RuntimeError, TypeError, ValueError) as e:  # fused not built for this device / dtype
            log.info("fused Adam unavailable (%s); using foreach", e)
    return torch.optim.Adam(params, lr=lr, foreach=True)


@functools.cache
def keep_freed_memory() -> bool:
    """Stop glibc from unmapping large freed blocks (and page-faulting them back next step).

    Sets M_MMAP_THRESHOLD to 32 MiB, M_TRIM_THRESHOLD to 2 GiB and M_TOP_PAD to 64 MiB for this process;
    a no-op (False) where libc is not glibc. The price is memory the process keeps instead of
    returning, bounded by its peak use.
    """
    if platform.system() != "Linux":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
        # 32 MiB is the highest mmap threshold glibc accepts on 64-bit (half its heap size).
        ok = (
            libc.mallopt(m_mmap_threshold, 32 << 20)
            and libc.mallopt(m_trim_threshold, (1 << 31) - 1)
            and libc.mallopt(m_top_pad, 64 << 20)
        )
        return bool(ok)
    except (OSError, AttributeError):
        return False
