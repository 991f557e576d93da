"""The batch path: a compiled per-vehicle kernel for replaying files (issue 7 point 6).

:class:`BatchFleet` has :class:`busenergy.engine.fleet.Fleet`'s interface and results; the
per-sample engine stays the one for live use. The kernel is C (``_ckernel``, built at
install; see :mod:`busenergy.engine.batch._kernel` for why), imported only when
:class:`BatchFleet` is first used (``import busenergy.engine`` never imports it), or by
:func:`warm_up_in_background`, which a command that will run the kernel calls first.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from busenergy.engine.batch.fleet import BatchFleet, unsupported

__all__ = ["BatchFleet", "unsupported", "warm_up", "warm_up_in_background"]

_warm_thread: threading.Thread | None = None


def warm_up() -> None:
    """Import the batch path (its fleet and the C kernel), once.

    The kernel itself loads in about a millisecond (it was numba's start-up, 0.9 s of CPU,
    before the loop was C); what remains is the fleet module's imports. Idempotent.
    """
    import busenergy.engine.batch.fleet  # noqa: F401  (the kernel and its fleet)


def warm_up_in_background() -> threading.Thread:
    """Start :func:`warm_up` in a daemon thread (once per process) and return it.

    A command that will run the kernel calls this before its other start-up work
    (opening the store, reading the first Parquet batches, which release the GIL) so that
    the batch path's imports overlap it; the first kernel call waits for it.
    """
    global _warm_thread
    if _warm_thread is None:
        import numpy  # noqa: F401  (imported here first: the thread never races its import)

        _warm_thread = threading.Thread(target=_warm_quietly, name="busenergy-batch-warm-up")
        _warm_thread.daemon = True
        _warm_thread.start()
    return _warm_thread


def _warm_quietly() -> None:
    try:
        warm_up()
    except Exception:  # noqa: BLE001, S110 - the first kernel call reports the real error
        pass


def __getattr__(name: str) -> Any:
    if name in ("BatchFleet", "unsupported"):
        from busenergy.engine.batch import fleet

        return getattr(fleet, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
