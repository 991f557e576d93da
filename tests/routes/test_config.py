"""Reading the routes file: bad files are RoutesErrors that say what to do."""

from __future__ import annotations

from pathlib import Path

import pytest

from busenergy.errors import RoutesError
from busenergy.routes import load_routes, write_routes
from tests.synth import route_set


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"\x80\x81 not text", r"is not UTF-8 text \(byte 0x80 at offset 0\); save it as UTF-8"),
        ("[[routes]]\nname = 'Gr\u00fcn'\n".encode("latin-1"), r"byte 0xfc at offset 21"),
    ],
)
def test_a_routes_file_that_is_not_utf8_is_a_routes_error(
    tmp_path: Path, content: bytes, match: str
) -> None:
    """Regression: a routes file saved as Latin-1 (or a binary file passed as --routes)
    ended in a UnicodeDecodeError traceback instead of one line naming the byte."""
    path = tmp_path / "routes.toml"
    path.write_bytes(content)
    with pytest.raises(RoutesError, match=match):
        load_routes(path)


def test_a_utf8_routes_file_with_non_ascii_ids_still_loads(tmp_path: Path) -> None:
    path = tmp_path / "routes.toml"
    write_routes(route_set(), path)
    text = path.read_text(encoding="utf-8")
    assert load_routes(path).ids == route_set().ids
    path.write_text(text.replace("T-A", "T-\u00c4"), encoding="utf-8")
    assert load_routes(path).ids[0] == "T-\u00c4"


def test_a_routes_file_with_a_byte_order_mark_loads(tmp_path: Path) -> None:
    """Regression: a routes file saved with a UTF-8 byte-order mark (Windows editors) was
    "not valid TOML: Invalid statement (at line 1, column 1)"; the mark is not content."""
    path = tmp_path / "routes.toml"
    write_routes(route_set(), path)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert load_routes(path).ids == route_set().ids
