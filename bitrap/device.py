"""The one place that turns a device name into a torch device, and the autocast context."""

from __future__ import annotations

import contextlib
import functools
import logging
import warnings

import torch


def resolve_device(name: str = "auto") -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cpu``, ``cuda``, ``cuda:N`` as given.

    ValueError (which the command line prints without a traceback) for a name torch does not know or
    for CUDA on a machine without it."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(f"--device {name!r}: expected auto, cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: CUDA is not available on this machine (use cpu or auto)")
    return dev


@functools.cache
def cpu_has_native_bf16() -> bool | None:
    """Whether this CPU multiplies bf16 in hardware (AVX512-BF16 or AMX); None where torch cannot tell."""
    probes = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    if not all(callable(p) for p in probes):
        return None
    return any(p() for p in probes)


@functools.cache
def _warn_slow_bf16() -> None:
    """Warn (once per process) that bf16 autocast on this CPU is emulated."""
    warnings.warn("precision bf16 on a CPU without bf16 hardware (no AVX512-BF16/AMX): autocast is emulated "
                  "and much slower than fp32 here; use --set run.precision=fp32", RuntimeWarning, stacklevel=3)
    logging.getLogger("bitrap").warning("bf16 requested on a CPU without bf16 hardware: expect it to be much "
                                        "slower than fp32")


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """bf16 autocast for the matrix products when ``precision == 'bf16'``, else a no-op.

    On a CPU without bf16 hardware (e.g. AMD Zen 3) autocast still works but is emulated, over 10x
    slower than fp32 for a GMM training step (measured: 30 steps took 52 s in fp32 and had not
    finished after 600 s in bf16): this warns once rather than silently switching to fp32.
    """
    if precision == "bf16":
        if device.type == "cpu" and cpu_has_native_bf16() is False:
            _warn_slow_bf16()
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


class Compiled(torch.nn.Module):
    """``model`` run through ``torch.compile``, falling back to the eager model (once, with a
    warning) where compilation fails, e.g. on a machine without a C++ compiler.

    Same inputs, outputs and random draws as ``model``; matrix-product roundings may differ by
    float round-off. The first call compiles (seconds to tens of seconds); with ``dynamic=True``
    later input sizes reuse that graph.
    """

    def __init__(self, model: torch.nn.Module, dynamic: bool | None = None, what: str = "model"):
        super().__init__()
        self.model, self.what = model, what
        # Kept out of the module tree, so that the weights appear once in state_dict() and parameters().
        self.__dict__["_compiled"] = torch.compile(model, dynamic=dynamic)
        self._failed = False

    def forward(self, *args, **kwargs):
        """``model(*args, **kwargs)``, compiled."""
        if self._failed:
            return self.model(*args, **kwargs)
        # The encoder's "all histories full?" branch is a graph break; dynamo warns about it at length.
        dynamo_log = logging.getLogger("torch._dynamo")
        level = dynamo_log.level
        dynamo_log.setLevel(logging.ERROR)
        gen = kwargs.get("generator")
        state = gen.get_state() if gen is not None else None
        try:
            return self._compiled(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 -- any backend failure: the same code, eager
            self._failed = True
            if state is not None:  # the eager retry makes the draws a failed attempt may have taken
                gen.set_state(state)
            warnings.warn(f"{self.what}: torch.compile failed ({type(e).__name__}: "
                          f"{str(e).splitlines()[0][:200] if str(e) else ''}); running eagerly", stacklevel=2)
            return self.model(*args, **kwargs)
        finally:
            dynamo_log.setLevel(level)
