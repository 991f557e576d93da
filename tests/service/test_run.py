"""``busenergy serve``'s configuration (busenergy.service.run): parsed and validated once."""

from __future__ import annotations

from pathlib import Path

import pytest

from busenergy.errors import InputError
from busenergy.service.run import ServeConfig, parse_listen


@pytest.mark.parametrize(
    "text, expected",
    [
        ("127.0.0.1:8080", ("127.0.0.1", 8080)),
        ("0.0.0.0:0", ("0.0.0.0", 0)),
        ("[::1]:9000", ("::1", 9000)),
        (" localhost:80 ", ("localhost", 80)),
    ],
)
def test_listen_addresses(text, expected):
    assert parse_listen(text) == expected


@pytest.mark.parametrize(
    "text, match",
    [
        ("8080", "expected HOST:PORT"),
        (":8080", "expected HOST:PORT"),
        ("host:http", "is not a number"),
        ("host:70000", "0..65535"),
    ],
)
def test_bad_listen_addresses_say_what_is_expected(text, match):
    with pytest.raises(InputError, match=match):
        parse_listen(text)


def test_config_is_validated_at_construction():
    ok = ServeConfig(Path("routes.toml"), "store.sqlite", port=0)
    assert ok.url == "http://127.0.0.1:0"
    assert ServeConfig(Path("r.toml"), "s.db", host="::1", port=1).url == "http://[::1]:1"
    with pytest.raises(InputError, match="--store is empty"):
        ServeConfig(Path("routes.toml"), "")
    with pytest.raises(InputError, match="expected a URL such as nats://HOST:PORT"):
        ServeConfig(Path("routes.toml"), "s.db", nats_url="127.0.0.1:4222")
    with pytest.raises(InputError, match="unknown log level 'loud'; known: debug, info"):
        ServeConfig(Path("routes.toml"), "s.db", log_level="loud")
    with pytest.raises(InputError, match="tick_s"):
        ServeConfig(Path("routes.toml"), "s.db", tick_s=0.0)
