"""Keep pyarrow from importing pandas in a process that reads through Arrow only.

pyarrow looks for pandas on nearly every call that builds or converts an array
(``pa.array``, ``Array.to_numpy``, compute functions with a scalar argument), to recognise
pandas objects: the first such call imports pandas (about 0.4-0.9 s of CPU), although the
batch path (Parquet -> Arrow -> numpy -> kernel -> Arrow -> CSV) never hands it one.

:func:`arrow_without_pandas` lets that first look fail (pandas is refused once, to
pyarrow's look only), so pyarrow goes on as in an environment without pandas, and
watches for pandas being imported later by anyone (a report, a test): right after that
import pyarrow is told, so from then on it treats pandas objects exactly as usual. The
process (the ``busenergy replay`` command) calls it first thing; a library import does
not.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
import threading
from collections.abc import Sequence
from types import ModuleType
from typing import Any

__all__ = ["arrow_without_pandas"]

_lock = threading.Lock()
_done = False


def _shim() -> Any:
    """pyarrow's lazy pandas importer, or None when this pyarrow has no such object."""
    import pyarrow.lib

    return getattr(pyarrow.lib, "_pandas_api", None)


class _RefusePandas(importlib.abc.MetaPathFinder):
    """Refuse ``pandas`` while pyarrow looks for it (one call, this thread)."""

    def __init__(self) -> None:
        self.ident = threading.get_ident()

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> None:
        if fullname == "pandas" and threading.get_ident() == self.ident:
            raise ImportError("busenergy: pyarrow reads and writes without pandas here")
        return None


class _TellPyarrow(importlib.abc.Loader):
    """pandas' own loader, then pyarrow told that pandas is there after all."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        module: ModuleType | None = self.inner.create_module(spec)
        return module

    def exec_module(self, module: ModuleType) -> None:
        self.inner.exec_module(module)
        shim = _shim()
        if shim is not None:
            shim.pd  # noqa: B018 - pyarrow imports pandas again (cached now) and uses it

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class _WatchPandas(importlib.abc.MetaPathFinder):
    """On the first import of ``pandas``: load it as usual, then tell pyarrow."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != "pandas":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.util.find_spec("pandas")
        if spec is None or spec.loader is None:
            return None
        spec.loader = _TellPyarrow(spec.loader)
        return spec


def arrow_without_pandas() -> bool:
    """Make pyarrow run without pandas until pandas is imported; True if it now does.

    Does nothing (False) when pandas is imported already or this pyarrow has no lazy
    pandas importer to ask. Idempotent.
    """
    global _done
    with _lock:
        if _done:
            return True
        if "pandas" in sys.modules:
            return False
        shim = _shim()
        if shim is None or "pandas" in sys.modules:
            return False
        refuse = _RefusePandas()
        sys.meta_path.insert(0, refuse)
        try:
            have = bool(shim.have_pandas)  # pyarrow's one look (pandas refused)
        finally:
            sys.meta_path.remove(refuse)
        if have:  # pyarrow had looked already and found it
            return False
        sys.meta_path.insert(0, _WatchPandas())
        _done = True
        return True
