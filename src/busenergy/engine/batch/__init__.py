"""The batch path: a compiled per-vehicle kernel for replaying files (issue 7 point 6).

:class:`BatchFleet` has :class:`busenergy.engine.fleet.Fleet`'s interface and results; the
per-sample engine stays the one for live use. numba is imported only when
:class:`BatchFleet` is first used (``import busenergy.engine`` never imports it), or by
:func:`warm_up_in_background`, which a command that will run the kernel calls first.
"""

from __future__ import annotations

import importlib.abc
import sys
import threading
from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from busenergy.engine.batch.fleet import BatchFleet, unsupported

__all__ = ["BatchFleet", "unsupported", "warm_up", "warm_up_in_background"]

_warm_thread: threading.Thread | None = None


class _NoBlasForThisThread(importlib.abc.MetaPathFinder):
    """Refuse ``scipy.linalg`` to one thread (numba's start-up probe of its BLAS).

    numba's numpy support probes at start-up whether scipy's BLAS is there (for
    ``np.dot`` and friends, which the kernel does not use) by importing
    ``scipy.linalg.cython_blas``, that is all of ``scipy.linalg`` first (about 0.2-0.3 s).
    Refused at ``scipy.linalg``, numba records "no BLAS" for this
    process: numba code using BLAS would not compile here, and there is none in busenergy.
    Other threads, and this one after the warm-up, import scipy as usual.
    """

    def __init__(self, ident: int) -> None:
        self.ident = ident

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> None:
        if fullname == "scipy.linalg" and threading.get_ident() == self.ident:
            raise ImportError("busenergy's batch kernel does not use BLAS")
        return None


def warm_up() -> None:
    """Import the kernel (numba) and initialise numba's compiler target, once.

    This is the fixed start-up cost of the batch path, paid before the first kernel call
    whether its code comes from the cache or is compiled (about 0.6-0.8 s of CPU, most of
    it numba's own imports and its target's registries). Idempotent and thread-safe
    (numba's global compiler lock).
    """
    finder = _NoBlasForThisThread(threading.get_ident())
    blocked = "scipy.linalg" not in sys.modules
    if blocked:
        sys.meta_path.insert(0, finder)
    try:
        from numba.core.compiler_lock import global_compiler_lock
        from numba.core.registry import cpu_target

        import busenergy.engine.batch.fleet  # noqa: F401  (numba, the kernel's functions)

        with global_compiler_lock:
            cpu_target.target_context.refresh()
    finally:
        if blocked:
            sys.meta_path.remove(finder)


def warm_up_in_background() -> threading.Thread:
    """Start :func:`warm_up` in a daemon thread (once per process) and return it.

    A command that will run the kernel calls this before its other start-up work
    (opening the store, reading the first Parquet batches, which release the GIL) so that
    numba's start-up overlaps it on a second core; the first kernel call waits for it.
    """
    global _warm_thread
    if _warm_thread is None:
        import numpy  # noqa: F401  (imported here first: the thread never races its import)

        _warm_thread = threading.Thread(target=_warm_quietly, name="busenergy-numba-warm-up")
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
