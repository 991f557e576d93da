"""``busenergy serve`` with the display, also before the API mounts it itself.

Runs the real ``busenergy`` command line (``busenergy.cli.main``) with the arguments
given. If :func:`busenergy.service.api.create_app` does not serve the display yet (no
``/static`` mount), it is wrapped so that it does (:func:`busenergy.web.mount_web`); once
the API wires the display in, this is plain ``busenergy serve``.

    python -m tests.web.serve_web serve --routes R --store S --listen 127.0.0.1:PORT
"""

from __future__ import annotations

import sys
from typing import Any


def _with_web() -> None:
    from busenergy.service import api
    from busenergy.web import mount_web

    original = api.create_app

    def create_app(service: Any, settings: Any = None, **options: Any) -> Any:
        app = original(service, settings, **options)
        if not any(getattr(r, "path", None) == "/static" for r in app.routes):
            mount_web(app, service)
        return app

    api.create_app = create_app  # type: ignore[assignment]


if __name__ == "__main__":
    _with_web()
    from busenergy.cli import main

    sys.argv = ["busenergy", *sys.argv[1:]]
    main()
