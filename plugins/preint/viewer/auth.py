"""The viewer's token: every HTTP and WebSocket request without it is refused (403).

The printed URL carries ``?token=T``; the page's response sets trame's session cookie (an
HMAC of T), which the page's own later requests (scripts, the WebSocket) carry.  trame checks
the WebSocket's cookie or secret itself too; this refuses everything else before it is served.
"""
from aiohttp import web
from trame_server import auth as trame_auth

REFUSED = "preint view: this viewer needs the token of the URL it printed (?token=...)\n"


def allowed(request, token, port):
    for name in ("token", trame_auth.SECRET_PARAM):
        if trame_auth.check_secret(token, request.query.get(name)):
            return True
    return trame_auth.check_cookie(token, request.headers, port)     # its HMAC, from the page's own origin


def protect(wslink_server, get_token):
    """Add the refusal to the web server trame made (aiohttp's), before it starts."""
    app = getattr(wslink_server, "app", None)
    if not isinstance(app, web.Application):
        raise RuntimeError("preint view: trame's web server is not aiohttp's; the token cannot be checked")

    def port():
        site = getattr(wslink_server, "site", None)
        server = getattr(site, "_server", None)
        sockets = getattr(server, "sockets", None) or []
        return sockets[0].getsockname()[1] if sockets else 0

    @web.middleware
    async def token_required(request, handler):
        token = get_token()
        if not allowed(request, token, port()):
            return web.Response(status=403, text=REFUSED)
        response = await handler(request)
        given = request.query.get("token")
        if given is not None and not response.prepared:
            for value in trame_auth.set_cookie_headers(token, given, request.host, port(),
                                                       request.headers.get("Cookie"), request.secure):
                response.headers.add("Set-Cookie", value)
        return response
    app.middlewares.insert(0, token_required)
