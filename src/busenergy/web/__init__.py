"""The display (SYSTEM.md 11, issue 10): a static web page served by ``busenergy serve``.

``static/`` holds the page (``index.html``, ES modules, CSS) and the vendored front-end
libraries (``static/vendor/``: uPlot, Leaflet, with their licences; refreshed from npm by
``scripts/vendor_web.sh``). Nothing is built at run time and nothing is fetched from
outside: the page talks only to the service's HTTP API and its SSE stream.

:func:`mount_web` adds to an app the few read-only endpoints the page needs beyond the
contract's API (:func:`busenergy.web.routes.make_router`) and serves the page at ``/``.
"""

from __future__ import annotations

from busenergy.web.routes import STATIC_DIR, make_router, mount_web

__all__ = ["STATIC_DIR", "make_router", "mount_web"]
