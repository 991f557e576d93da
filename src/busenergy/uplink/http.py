"""The HTTP uplink: ``POST /api/telemetry`` with a protobuf body, the 202 answer as the ack.

The service's HTTP ingest answers ``202`` with the ack of :mod:`busenergy.uplink.protocol`
(``{"vehicle_id":..,"boot_id":..,"seq":..,"outcome":..}``); a bad message ``4xx`` with a
``detail`` (the message is not sent again: :class:`UplinkError` with ``transient=False``);
a stopping service ``503`` (sent again later).

The HTTP API takes telemetry only: predictions and trips from a bus go over ``nats://`` or
``mqtt://`` (``send("predictions", ...)`` raises a non-transient :class:`UplinkError`
saying so).
"""

from __future__ import annotations

import ssl
from typing import TYPE_CHECKING, Any

from busenergy.uplink.protocol import Ack, UplinkError, check_kind

if TYPE_CHECKING:
    import httpx

#: The ingest endpoint (busenergy.service.api).
TELEMETRY_PATH = "/api/telemetry"

#: Content type of a protobuf telemetry batch.
PROTOBUF = "application/x-protobuf"


class HttpUplink:
    """Telemetry to a ``busenergy serve`` over its HTTP ingest.

    Parameters
    ----------
    url : str
        The service, ``http://HOST:PORT`` (or ``https://``).
    ack_timeout_s : float
        Time to wait for each answer [s].
    max_connections : int
        Connections kept open to the service (concurrent requests) [1].
    transport : httpx.AsyncBaseTransport, optional
        Injected transport (``httpx.MockTransport`` in tests).
    token : str, optional
        The service's write token (``busenergy serve --write-token``), sent as
        ``Authorization: Bearer <token>``.
    verify : ssl.SSLContext, optional
        TLS context checking an ``https://`` service's certificate (default: the system's).
    """

    #: Concurrent requests travel on several connections and may overtake each other.
    ordered = False

    def __init__(
        self,
        url: str,
        ack_timeout_s: float = 5.0,
        max_connections: int = 16,
        transport: httpx.AsyncBaseTransport | None = None,
        token: str | None = None,
        verify: ssl.SSLContext | None = None,
    ) -> None:
        if ack_timeout_s <= 0:
            raise ValueError(f"ack_timeout_s must be > 0 s, got {ack_timeout_s}")
        self.url = url.rstrip("/")
        self.ack_timeout_s = ack_timeout_s
        self.max_connections = max_connections
        self._transport = transport
        self._token = token
        self._verify = verify
        self._client: httpx.AsyncClient | None = None
        self._closed = False

    def _http(self) -> httpx.AsyncClient:
        import httpx

        if self._client is None:
            headers = {"content-type": PROTOBUF, "accept": "application/json"}
            if self._token:
                headers["authorization"] = f"Bearer {self._token}"
            self._client = httpx.AsyncClient(
                base_url=self.url,
                timeout=httpx.Timeout(self.ack_timeout_s),
                limits=httpx.Limits(
                    max_connections=self.max_connections,
                    max_keepalive_connections=self.max_connections,
                ),
                transport=self._transport,
                headers=headers,
                verify=self._verify if self._verify is not None else True,
            )
        return self._client

    async def send(self, kind: str, vehicle_id: str, payload: bytes) -> None:
        """Send one message; return once the service took it (see :meth:`deliver`)."""
        (await self.deliver(kind, vehicle_id, payload)).raise_for_outcome(self.url)

    async def deliver(self, kind: str, vehicle_id: str, payload: bytes) -> Ack:
        """POST one telemetry batch; the service's ack.

        Raises
        ------
        UplinkError
            The service cannot be reached or did not answer in time (transient), answered
            4xx (not transient: the reason is the service's), 5xx (transient), or ``kind``
            is not ``telemetry`` (not transient).
        """
        import httpx

        check_kind(kind)
        if self._closed:
            raise UplinkError("the uplink is closed; open a new one", transient=False)
        if kind != "telemetry":
            raise UplinkError(
                f"{self.url} takes telemetry only over HTTP (POST {TELEMETRY_PATH}); send "
                f"{kind} over a nats:// or mqtt:// uplink",
                transient=False,
            )
        try:
            response = await self._http().post(TELEMETRY_PATH, content=payload)
        except httpx.TimeoutException:
            raise UplinkError(
                f"no answer from {self.url} within {self.ack_timeout_s:g} s"
            ) from None
        except httpx.TransportError as exc:
            raise UplinkError(
                f"cannot reach {self.url} ({exc or type(exc).__name__}); check that "
                "busenergy serve runs there (--listen HOST:PORT)"
            ) from None
        return self._ack(response, vehicle_id)

    def _ack(self, response: httpx.Response, vehicle_id: str) -> Ack:
        status = response.status_code
        body: Any
        try:
            body = response.json()
        except ValueError:
            body = None
        detail = ""
        if isinstance(body, dict):
            detail = str(body.get("detail") or body.get("error") or "")
        if 200 <= status < 300:
            if not isinstance(body, dict) or not isinstance(body.get("outcome"), str):
                raise UplinkError(
                    f"{self.url}{TELEMETRY_PATH} answered {status} without an outcome: "
                    f"{response.text[:120]!r}; is this a busenergy service?",
                    transient=False,
                )
            return Ack.from_json(response.content)
        reason = detail or response.text[:200] or response.reason_phrase
        if status in (404, 405):
            raise UplinkError(
                f"{self.url}{TELEMETRY_PATH} answered {status} ({reason}); is this a "
                "busenergy serve URL?",
                transient=False,
            )
        if status in (408, 429) or status >= 500:
            raise UplinkError(f"{self.url} answered {status}: {reason}", transient=True)
        raise UplinkError(
            f"{self.url} rejected the telemetry of {vehicle_id} ({status}): {reason}",
            transient=False,
        )

    async def close(self) -> None:
        """Close the connections; later sends raise :class:`UplinkError`."""
        self._closed = True
        client, self._client = self._client, None
        if client is not None:
            await client.aclose()
