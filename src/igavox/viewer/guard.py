"""Who may talk to the viewer server: the ``Host`` header and the access token.

* **Host.** A page of another site can make the browser send requests to the
  viewer by pointing its own domain name at 127.0.0.1 (DNS rebinding); its
  requests then carry that name in ``Host``.  A server listening on loopback
  accepts only ``localhost``, ``127.0.0.1`` and ``[::1]`` with its port; one
  listening on a named address also that address.  On a wildcard address
  (``0.0.0.0``, ``::``) any name is accepted: the token guards it.
* **Token.** A server listening beyond loopback requires a random token on
  every request: ``?token=`` in the printed URL, after which the page's
  requests carry it as a cookie (``igavox_token_PORT``, set on the first load), or
  the ``X-Igavox-Token`` header.

Refusals are the usual JSON errors (403, 421 for a wrong ``Host``).
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets

from aiohttp import web

__all__ = ["Guard", "GUARD", "guard", "is_loopback", "new_token", "COOKIE"]

COOKIE = "igavox_token"
_WILDCARD = ("0.0.0.0", "::", "")


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an interface to listen on) is loopback only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    """A random access token (URL safe, 192 bits)."""
    return secrets.token_urlsafe(24)


class Guard:
    """The server's rules, completed when it listens (the port is known then).

    Attributes
    ----------
    token : str or None
        Required on every request when set.
    hosts : set of str or None
        The accepted ``Host`` values (lower case, with the port); None: any
        (until :meth:`listen`).
    """

    def __init__(self, token: str | None = None):
        self.token = token
        self.hosts: set[str] | None = None
        #: the token's cookie: one per port (cookies are per host, not per port, and two
        #: servers on one machine have two tokens)
        self.cookie = COOKIE

    def listen(self, host: str, port: int) -> None:
        """Accept the ``Host`` names of a server listening on ``host:port``."""
        self.cookie = f"{COOKIE}_{port}"
        if host in _WILDCARD:
            self.hosts = None
            return
        names = {"localhost", "127.0.0.1", "[::1]"}
        h = host.lower()
        names.add(f"[{h.strip('[]')}]" if ":" in h else h)
        self.hosts = {f"{n}:{port}" for n in names}
        if port == 80:
            self.hosts |= names

    def check(self, request) -> web.Response | None:
        """The refusal of a request, or None when it may go on."""
        from .http import error_response
        if self.hosts is not None:
            host = (request.headers.get("Host") or "").lower()
            if host not in self.hosts:
                return error_response(421, f"Host {host[:80]!r} is not this server's "
                                      "address (a page of another site?); refused")
        if self.token is not None:
            given = (request.query.get("token") or request.headers.get("X-Igavox-Token")
                     or request.cookies.get(self.cookie) or "")
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return error_response(403, "this server needs its access token: open the "
                                      "URL it printed (with ?token=...)")
        return None


#: the application's :class:`Guard`
GUARD = web.AppKey("igavox.guard", Guard)


@web.middleware
async def guard(request, handler):
    """The :class:`Guard` of the application (``app[GUARD]``), then the handler;
    the token given in the query becomes the page's cookie."""
    g: Guard = request.app[GUARD]
    refused = g.check(request)
    if refused is not None:
        return refused
    response = await handler(request)
    if g.token is not None and request.query.get("token") == g.token:
        response.set_cookie(g.cookie, g.token, httponly=True, samesite="Strict", path="/")
    return response
