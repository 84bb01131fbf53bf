"""Memory hygiene between a study's phases."""

from __future__ import annotations

import ctypes
import gc


def release_freed_memory() -> None:
    """Hands a finished phase's freed heap back to the OS. glibc keeps it
    otherwise, and each phase's peak then stacks on the last one's."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
