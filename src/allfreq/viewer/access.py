"""Who may use a viewer's server: an access token when it listens beyond this machine (as Jupyter does).

``allfreq view --host`` other than a loopback address makes a random token (or takes ``--token``) and prints the
page's URL with it (``/?token=...``). The page, its files, the API and the WebSocket answer 403 to a request that
carries no valid token: in the ``token`` query parameter, an ``Authorization: token ...`` header, or the
``allfreq_token`` cookie that the first valid visit sets (``HttpOnly``, ``SameSite=Strict``), so the page's own
requests carry it without knowing it. The WebSocket's Origin check (:mod:`allfreq.viewer.server`) stays.
On loopback no token is needed (``--token`` still sets one); ``--no-token`` off loopback is refused. A token sent
in clear text is only as safe as the network: ``--certfile`` / ``--keyfile`` serve HTTPS and WSS.
"""

from __future__ import annotations

import hmac
import ipaddress
import re
import secrets
from http.cookies import SimpleCookie
from urllib.parse import parse_qs

from ..errors import InputError

__all__ = ["TokenGuard", "is_loopback", "access_token", "COOKIE"]

#: Name of the cookie that carries the token after the first valid visit.
COOKIE = "allfreq_token"
#: Bytes of randomness in a generated token (``secrets.token_urlsafe``: 32 URL-safe characters).
TOKEN_BYTES = 24


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) only accepts connections from this machine."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to any interface


def access_token(host: str, token: str | None, no_token: bool) -> str | None:
    """The token a server bound to ``host`` requires (None: none), from ``--token`` / ``--no-token``.

    Raises
    ------
    InputError
        ``--no-token`` off loopback, ``--token`` together with ``--no-token``, or an empty ``--token``.
    """
    if token is not None and no_token:
        raise InputError("--token and --no-token contradict each other")
    if token is not None:
        if not re.fullmatch(r"[A-Za-z0-9._~-]{8,}", token):
            raise InputError("--token must be at least 8 URL-safe characters (letters, digits, . _ ~ -)")
        return token
    if is_loopback(host):
        return None
    if no_token:
        raise InputError(f"--no-token is refused with --host {host}: anyone who can reach it could drive the viewer "
                         "(bind 127.0.0.1, or keep the token)")
    return secrets.token_urlsafe(TOKEN_BYTES)


class TokenGuard:
    """ASGI middleware: requests (HTTP and WebSocket) without ``token`` get 403; a valid ``?token=`` on a page
    request sets the cookie that later requests carry."""

    def __init__(self, app, token: str) -> None:
        self.app, self.token = app, token

    def _valid(self, candidate: str | None) -> bool:
        return candidate is not None and hmac.compare_digest(candidate.encode(), self.token.encode())

    def _presented(self, scope) -> tuple[bool, bool]:
        """``(valid, from the query)``: whether the request carries the token, and whether in its URL."""
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        if any(self._valid(q) for q in query.get("token", [])):
            return True, True
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        auth = headers.get("authorization", "")
        if auth.lower().startswith("token ") and self._valid(auth[6:].strip()):
            return True, False
        jar = SimpleCookie()
        try:
            jar.load(headers.get("cookie", ""))
        except Exception:  # noqa: BLE001 - a malformed cookie header is no token
            return False, False
        return (COOKIE in jar and self._valid(jar[COOKIE].value)), False

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        valid, in_query = self._presented(scope)
        if not valid:
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})  # before accept: uvicorn answers 403
                return
            await send({"type": "http.response.start", "status": 403,
                        "headers": [(b"content-type", b"text/plain; charset=utf-8")]})
            await send({"type": "http.response.body",
                        "body": b"403: this viewer needs its access token (the URL that allfreq view printed)\n"})
            return
        if not in_query or scope["type"] != "http":
            return await self.app(scope, receive, send)
        secure = "; Secure" if scope.get("scheme") == "https" else ""
        cookie = f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict{secure}".encode("latin-1")

        async def with_cookie(message):
            if message["type"] == "http.response.start":
                message = dict(message)
                message["headers"] = [*message.get("headers", []), (b"set-cookie", cookie)]
            await send(message)

        return await self.app(scope, receive, with_cookie)


def check_tls(certfile: str | None, keyfile: str | None) -> None:
    """``--certfile`` and ``--keyfile`` go together and name readable files (else one clear error)."""
    if (certfile is None) != (keyfile is None):
        raise InputError("--certfile and --keyfile go together (HTTPS needs both)")
    for flag, f in (("--certfile", certfile), ("--keyfile", keyfile)):
        if f is not None:
            try:
                with open(f, "rb") as fh:
                    fh.read(1)
            except OSError as exc:
                raise InputError(f"{flag} {f}: {exc.strerror or exc}") from None
