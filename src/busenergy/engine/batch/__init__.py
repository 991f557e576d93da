"""The batch path: a compiled per-vehicle kernel for replaying files (issue 7 point 6).

:class:`BatchFleet` has :class:`busenergy.engine.fleet.Fleet`'s interface and results; the
per-sample engine stays the one for live use. numba is imported only when
:class:`BatchFleet` is first used (``import busenergy.engine`` never imports it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from busenergy.engine.batch.fleet import BatchFleet, unsupported

__all__ = ["BatchFleet", "unsupported"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from busenergy.engine.batch import fleet

        return getattr(fleet, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
