"""Keep freed memory in the process: glibc's malloc set so that a training step does not page
fresh memory in every time it allocates a tensor.

torch's CPU tensors come from malloc. glibc serves a large block (over its mmap threshold,
128 KiB until the first large free, at most 32 MiB) with a fresh mmap and gives it back on
free, and trims the top of the heap once more than its trim threshold is free. A MAPPO step
allocates and frees tens of MB of activations, so every step touches those pages anew: on this
project's machine one minibatch step of the attention gain actor took 5 600-7 400 minor page
faults (17-21 ms of system time, and slower user time around it), 131-184 ms against 97-137 ms
with the settings below, and the MLP [256, 256, 256] 39-47 ms against 26-35 ms
(results/bench/README.md). With them, freed blocks stay in the heap for the next step; the
cost is that the process keeps its peak heap resident instead of returning it.

``keep_freed_memory`` is called when this package registers itself with BenchMARL (on import,
and by the hydra plugin of ``python -m benchmarl.run``), so every run in the environment, any
model on any task, trains the same way, and the benches time every model alike.
``GAINGAIN_KEEP_FREED_MEMORY=0`` leaves malloc as it is. Elsewhere than glibc (macOS, musl)
there is no ``mallopt`` and nothing is changed.
"""

from __future__ import annotations

import ctypes
import logging
import os

_log = logging.getLogger(__name__)

ENV_SWITCH = "GAINGAIN_KEEP_FREED_MEMORY"
# mallopt parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
# glibc's largest mmap threshold on 64-bit: blocks above it still get their own mapping
MMAP_THRESHOLD_BYTES = 32 * 2**20
TRIM_THRESHOLD_BYTES = 2**30

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Sets glibc's mmap and trim thresholds once per process (module docstring). Returns
    whether malloc now keeps freed memory; False where the switch is off or there is no glibc."""
    global _applied
    if _applied is not None:
        return _applied
    switch = os.environ.get(ENV_SWITCH, "1")
    if switch not in ("0", "1"):
        raise ValueError(f"{ENV_SWITCH}={switch!r}: expected 1 (keep freed memory, the default) or 0")
    _applied = False
    if switch == "1":
        libc = glibc()
        if libc is not None:
            _applied = bool(
                libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
                and libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
            )
            _log.info(
                "benchmarl-gaingain: glibc malloc keeps freed memory (mmap threshold %d MiB, trim "
                "threshold %d MiB); %s=0 turns this off", MMAP_THRESHOLD_BYTES >> 20,
                TRIM_THRESHOLD_BYTES >> 20, ENV_SWITCH,
            )
    return _applied


def glibc():
    """The process's own C library when it is glibc, else None. Read from the symbols already
    loaded (no library search, which runs ldconfig in a subprocess at every import)."""
    libc = ctypes.CDLL(None)
    if not hasattr(libc, "mallopt") or not hasattr(libc, "gnu_get_libc_version"):
        return None
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return libc
