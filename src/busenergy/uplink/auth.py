"""Credentials and TLS of a broker connection, shared by the senders and the service.

A :class:`BrokerAuth` says how a NATS or MQTT client proves who it is (README "Security"):

- NATS: ``nats_creds`` is an NKey seed file (``busenergy security nats-config`` writes one
  per bus, ``<vehicle_id>.nk``) or a JWT ``.creds`` file; or ``nats_user`` and
  ``nats_password`` (also as URL userinfo, ``nats://user:password@host:4222``).
  ``nats_inbox`` is the prefix of the client's reply subjects: a bus's account may read only
  ``_INBOX.<vehicle_id>.>``, so its acks cannot be read by another bus.
- MQTT: ``mqtt_user`` and ``mqtt_password`` (also as URL userinfo).
- TLS: a ``tls://`` NATS URL or an ``mqtts://`` MQTT URL; ``tls_ca`` is the CA bundle that
  signed the broker's certificate (default: the system's), ``tls_cert``/``tls_key`` a
  client certificate when the broker asks for one.

Imports only the standard library.
"""

from __future__ import annotations

import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from busenergy.errors import InputError

#: nats-py's inbox prefix (reply subjects ``_INBOX.<id>.<n>``).
DEFAULT_INBOX = "_INBOX"

#: First line of a JWT credentials file (``nsc``), as opposed to a bare NKey seed.
_JWT_MARK = "-----BEGIN NATS USER JWT-----"


def redact_url(url: str) -> str:
    """``url`` with the password of its userinfo replaced by ``***`` (for logs, /healthz)."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    user = parts.username or ""
    host = parts.netloc.rpartition("@")[2]
    return parts._replace(netloc=f"{user}:***@{host}").geturl()


@dataclass(frozen=True)
class BrokerAuth:
    """How a broker client authenticates and encrypts (the module docstring).

    Attributes
    ----------
    nats_creds : Path or None
        NKey seed file (``U...`` user seed, ``S...`` text) or JWT ``.creds`` file.
    nats_user, nats_password : str or None
        NATS user and password (given together).
    nats_inbox : str
        Prefix of this client's NATS reply subjects.
    mqtt_user, mqtt_password : str or None
        MQTT user and password (the password needs the user).
    tls_ca : Path or None
        CA bundle to check the broker's certificate with (default: the system's).
    tls_cert, tls_key : Path or None
        Client certificate and its key (given together).
    """

    nats_creds: Path | None = None
    nats_user: str | None = None
    nats_password: str | None = None
    nats_inbox: str = DEFAULT_INBOX
    mqtt_user: str | None = None
    mqtt_password: str | None = None
    tls_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None

    def __post_init__(self) -> None:
        if (self.nats_user is None) != (self.nats_password is None):
            raise InputError("give --nats-user and --nats-password together")
        if self.nats_creds is not None and self.nats_user is not None:
            raise InputError("give either --nats-creds or --nats-user/--nats-password, not both")
        if self.mqtt_password is not None and self.mqtt_user is None:
            raise InputError("--mqtt-password needs --mqtt-user")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise InputError("give --tls-client-cert and --tls-client-key together")
        inbox = self.nats_inbox
        if not inbox or any(c in inbox for c in " \t\r\n*>") or inbox.endswith("."):
            raise InputError(
                f"NATS inbox prefix {inbox!r} must be subject tokens without wildcards, "
                f"e.g. {DEFAULT_INBOX}.bus7"
            )
        for name in ("nats_creds", "tls_ca", "tls_cert", "tls_key"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise InputError(
                    f"{name.replace('_', '-')} file {str(path)!r} does not exist; give the "
                    "path of the file busenergy security (or your PKI) wrote"
                )

    def with_inbox(self, inbox: str) -> BrokerAuth:
        """The same credentials with another NATS inbox prefix (the bus's own)."""
        from dataclasses import replace

        return replace(self, nats_inbox=inbox)

    def ssl_context(self) -> ssl.SSLContext:
        """A client TLS context: the broker's certificate checked against ``tls_ca``."""
        ctx = ssl.create_default_context(cafile=str(self.tls_ca) if self.tls_ca else None)
        if self.tls_cert is not None and self.tls_key is not None:
            ctx.load_cert_chain(str(self.tls_cert), str(self.tls_key))
        return ctx

    def nats_options(self, url: str) -> dict[str, Any]:
        """Keyword arguments of ``nats.connect`` for these credentials and ``url``."""
        out: dict[str, Any] = {"inbox_prefix": self.nats_inbox}
        if self.nats_creds is not None:
            text = Path(self.nats_creds).read_text(encoding="utf-8", errors="replace")
            if _JWT_MARK in text:
                out["user_credentials"] = str(self.nats_creds)
            else:
                seed = text.strip()
                if not seed.startswith("SU"):
                    raise InputError(
                        f"--nats-creds {str(self.nats_creds)!r} is neither an NKey user seed "
                        "(a line starting SU) nor a JWT .creds file"
                    )
                out["nkeys_seed_str"] = seed
        if self.nats_user is not None:
            out["user"] = self.nats_user
            out["password"] = self.nats_password
        if urlsplit(url).scheme == "tls" or self.tls_ca is not None or self.tls_cert is not None:
            out["tls"] = self.ssl_context()
        return out

    def mqtt_credentials(self, url: str) -> tuple[str | None, str | None]:
        """(user, password): these, else the URL's userinfo."""
        if self.mqtt_user is not None:
            return self.mqtt_user, self.mqtt_password
        parts = urlsplit(url)
        user = unquote(parts.username) if parts.username else None
        password = unquote(parts.password) if parts.password else None
        return user, password


#: No credentials, no client certificate (the shared test brokers, a closed network).
NO_AUTH = BrokerAuth()

__all__ = ["DEFAULT_INBOX", "NO_AUTH", "BrokerAuth", "redact_url"]
