"""The scope's web server (tornado): the page, its plotting library, the data, the stop control.

Two sources behind one page: a live run (:class:`.stream.LiveStream`, in a process of its
own started by :mod:`.live`; ``python -m orchestrator.scope.server`` reads its
configuration as the first line of its standard input) and recorded runs
(:mod:`.runs`, served by ``cosim scope`` in its own process).

Security: on loopback the ``Host`` header must name the loopback address and port (no
DNS rebinding); elsewhere every request must carry the token (``?token=`` on the page's
URL, then a same-site cookie). The stop control takes a POST with a custom header, which
a page of another origin cannot send without a CORS preflight this server never grants.
"""
from __future__ import annotations

import asyncio
import hmac
import json
import logging
import os
import socket
import sys
import time

import tornado.httpserver
import tornado.ioloop
import tornado.iostream
import tornado.web
import tornado.websocket

from .page import WEB, check_page, uplot_dir
from .views import VIEWS, rig_conventions

__all__ = ["make_app", "Security", "serve", "check_page", "main"]

COOKIE = "cosim_scope_token"
POLL_S = 0.04
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1", "[::1]")
log = logging.getLogger("cosim.scope")


class Security:
    """Which requests are served: the Host check on loopback, the token elsewhere."""

    def __init__(self, port: int, token: str | None):
        self.port, self.token = port, token

    def allowed(self, handler: tornado.web.RequestHandler) -> bool:
        if self.token is None:
            host, _, port = handler.request.host.rpartition(":")
            return host in LOOPBACK_NAMES and port == str(self.port)
        given = handler.get_query_argument("token", None) or handler.get_cookie(COOKIE) or ""
        return hmac.compare_digest(given.encode(), self.token.encode())


class _Base(tornado.web.RequestHandler):
    def initialize(self, app_state):
        self.state = app_state

    def prepare(self):
        if not self.state["security"].allowed(self):
            raise tornado.web.HTTPError(403, reason="this page needs the URL the command printed")
        self.set_header("Cache-Control", "no-store")
        self.set_header("X-Content-Type-Options", "nosniff")
        self.set_header("Content-Security-Policy", "default-src 'self'; connect-src 'self'; img-src 'self' data:")

    def write_json(self, data, status: int = 200):
        self.set_status(status)
        self.set_header("Content-Type", "application/json")
        self.finish(json.dumps(data, allow_nan=False))


class _Index(_Base):
    def get(self):
        token = self.state["security"].token
        if token and self.get_query_argument("token", None):
            self.set_cookie(COOKIE, token, httponly=True, samesite="Strict")
        self.set_header("Content-Type", "text/html; charset=utf-8")
        self.finish((WEB / "index.html").read_bytes())


class _Static(_Base):
    FILES = {"scope.js": ("application/javascript", WEB), "scope.css": ("text/css", WEB),
             "uPlot.iife.min.js": ("application/javascript", None), "uPlot.min.css": ("text/css", None)}

    def get(self, name):
        if name not in self.FILES:
            raise tornado.web.HTTPError(404)
        kind, folder = self.FILES[name]
        self.set_header("Content-Type", kind)
        self.finish(((folder or uplot_dir()) / name).read_bytes())


class _Info(_Base):
    def get(self):
        self.write_json(self.state["info"]())


class _Data(_Base):
    def get(self):
        runs = self.state.get("runs")
        if runs is None:
            raise tornado.web.HTTPError(404)
        try:
            run = runs[int(self.get_query_argument("run", "0"))]
            names = [n for n in self.get_query_argument("cols", "").split(",") if n]
            t0 = float(self.get_query_argument("t0", "-inf"))
            t1 = float(self.get_query_argument("t1", "inf"))
            points = int(self.get_query_argument("points", "2000"))
        except (ValueError, IndexError):
            raise tornado.web.HTTPError(400, reason="run, cols, t0, t1, points") from None
        self.write_json(run.window(names, t0, t1, points))


class _Stop(_Base):
    def post(self):
        stream = self.state.get("stream")
        if stream is None:
            raise tornado.web.HTTPError(404)
        if self.request.headers.get("X-Cosim-Scope") != "stop":
            raise tornado.web.HTTPError(403, reason="the stop control sends X-Cosim-Scope: stop")
        origin = self.request.headers.get("Origin")
        if origin is not None and origin != f"{self.request.protocol}://{self.request.host}":
            raise tornado.web.HTTPError(403, reason="a stop from another origin")
        try:
            confirmed = json.loads(self.request.body or b"{}").get("confirm") == "stop"
        except ValueError:
            confirmed = False
        if not confirmed:
            self.write_json({"stopping": False, "message": "not confirmed"}, 400)
            return
        ok, message = stream.request_stop()
        log.warning("stop requested from the page: %s", message)
        self.write_json({"stopping": ok, "message": message}, 202 if ok else 409)


class _Live(tornado.websocket.WebSocketHandler):
    def initialize(self, app_state):
        self.state = app_state
        self.client = None

    def prepare(self):
        if not self.state["security"].allowed(self):
            raise tornado.web.HTTPError(403)

    def open(self):
        stream = self.state["stream"]
        self.client = stream.connect(self._send)
        self._send(stream.hello())

    def _send(self, message: dict):
        try:
            return self.write_message(json.dumps(message, allow_nan=False))
        except tornado.websocket.WebSocketClosedError:
            return None

    def on_message(self, text):
        try:
            msg = json.loads(text)
            self.state["stream"].subscribe(self.client, list(msg.get("subscribe", [])),
                                           float(msg.get("window", 10)), int(msg.get("seq", 0)))
        except (ValueError, TypeError, AttributeError):
            pass  # a page sends only what its own script builds

    def on_close(self):
        if self.client is not None:
            self.state["stream"].disconnect(self.client)


def make_app(state: dict) -> tornado.web.Application:
    """``state``: security, info() and either stream (live) or runs (recorded)."""
    routes = [(r"/", _Index), (r"/static/([\w.]+)", _Static), (r"/api/info", _Info), (r"/api/data", _Data),
              (r"/api/stop", _Stop), (r"/ws", _Live)]
    return tornado.web.Application([(p, h, {"app_state": state}) for p, h in routes], websocket_ping_interval=5,
                                   websocket_max_message_size=1 << 20)


def serve(sock: socket.socket, state: dict) -> tornado.httpserver.HTTPServer:
    server = tornado.httpserver.HTTPServer(make_app(state), xheaders=False)
    server.add_sockets([sock])
    return server


# -- the live run's server process ------------------------------------------------------------
def _read_config() -> dict:
    line = b""
    while not line.endswith(b"\n"):  # byte by byte: nothing after the line is taken from the pipe
        chunk = os.read(0, 1)
        if not chunk:
            raise SystemExit("no configuration on standard input")
        line += chunk
    return json.loads(line)


async def _follow_run(stream, state) -> None:
    """Lines from the run (begin, end) until its end or its standard input closes."""
    pipe = tornado.iostream.PipeIOStream(0)
    ended = False
    try:
        while True:
            msg = json.loads(await pipe.read_until(b"\n", max_bytes=1 << 24))
            if "begin" in msg:
                stream.begin(msg["begin"])
                for client in list(stream.clients):
                    client.send(stream.hello())
            elif "end" in msg:
                stream.end(msg["end"])
                ended = True
    except tornado.iostream.StreamClosedError:
        if not ended:
            stream.end({"state": "lost", "message": "the run's process ended without saying how (killed?)"})
    await _hand_over(stream)


async def _hand_over(stream, linger: float = 1.0) -> None:
    """The outcome to every page (once its frame in flight has left), then the server
    ends; a page slower than ``linger`` gets what it got."""
    deadline = time.monotonic() + linger

    async def frames_gone() -> bool:
        while any(c.pending is not None and not c.pending.done() for c in stream.clients):
            if time.monotonic() > deadline:
                return False
            await asyncio.sleep(0.02)
        return True

    if await frames_gone():
        stream.push(time.monotonic(), final=True)
        await frames_gone()


def _live_main(config: dict) -> None:
    from .stream import LiveStream

    os.nice(10)
    logging.basicConfig(format="cosim scope: %(message)s", level=logging.WARNING, stream=sys.stderr)
    logging.getLogger("tornado.access").setLevel(logging.ERROR)
    sock = socket.socket(fileno=config["socket_fd"])
    stream = LiveStream(config.get("describe", {}), config["memory_fd"], config["parent"], rig_conventions())
    state = {"security": Security(sock.getsockname()[1], config.get("token")), "stream": stream,
             "info": lambda: {"mode": "live", "views": VIEWS}}

    async def run():
        serve(sock, state)
        ticker = tornado.ioloop.PeriodicCallback(lambda: (stream.poll(), stream.push(time.monotonic())),
                                                 POLL_S * 1e3)
        ticker.start()
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        os.dup2(2, 1)  # nothing more on the pipe the run reads
        await _follow_run(stream, state)
        ticker.stop()

    asyncio.run(run())


def main() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run's Ctrl-C is the run's; its outcome comes by the pipe
    config = _read_config()
    if config.get("mode") != "live":
        raise SystemExit("python -m orchestrator.scope.server serves live runs; use cosim scope for recorded ones")
    _live_main(config)
    os._exit(0)


if __name__ == "__main__":
    main()
