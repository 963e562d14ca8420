"""A viewer server under test (``igavox view STORE --port 0`` in its own session), a raw
HTTP client, and the classification of one HTTP answer.

The client is http.client with the request target sent as given, so that
``..`` and percent-escapes reach the server unnormalized.  The server's
stderr is collected by a thread: a traceback it prints during a request
counts against that request.
"""

from __future__ import annotations

import http.client
import json
import re
import subprocess
import threading
import time
import zlib

import core
from core import Outcome


class Server:
    def __init__(self, store, cwd, extra=(), env=None, wait=30.0):
        self.cmd = core.igavox_cmd(["view", store, "--port", "0", *extra])
        self.shown = "igavox " + core.show(["view", store, "--port", "0", *extra])
        self.p = core.spawn(self.cmd, cwd, core.base_env(env))
        self.out: list[str] = []
        self.err: list[str] = []
        self._mark = 0
        for stream, sink in ((self.p.stdout, self.out), (self.p.stderr, self.err)):
            threading.Thread(target=self._pump, args=(stream, sink), daemon=True).start()
        self.port, self.host = None, ""
        t0 = time.monotonic()
        while time.monotonic() - t0 < wait and self.p.poll() is None:
            m = re.search(r"http://([^/ ]*):(\d+)/", "".join(self.out))
            if m:
                self.host, self.port = m.group(1), int(m.group(2))
                break
            time.sleep(0.05)
        self.started = time.monotonic() - t0

    @staticmethod
    def _pump(stream, sink):
        for raw in iter(stream.readline, b""):
            sink.append(raw.decode("utf-8", "replace"))

    def alive(self) -> bool:
        return self.p.poll() is None

    def exit_run(self, timeout=5.0) -> core.Run:
        """The server as a finished command (it exited or is stopped now)."""
        try:
            self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
        timed = self.p.poll() is None
        self.stop()
        time.sleep(0.1)
        return core.Run(None if timed else self.p.returncode, "".join(self.out),
                        "".join(self.err), self.started, timed, self.shown)

    def new_err(self) -> str:
        text = "".join(self.err[self._mark:])
        self._mark = len(self.err)
        return text

    def request(self, method, target, body=None, headers=None, timeout=20.0):
        """(status, headers, body bytes); raises TimeoutError."""
        self.new_err()
        c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=timeout)
        try:
            c.putrequest(method, target, skip_accept_encoding=True)
            hdrs = dict(headers or {})
            if body is not None:
                hdrs.setdefault("Content-Length", str(len(body)))
                hdrs.setdefault("Content-Type", "application/json")
            for k, v in hdrs.items():
                c.putheader(k, v)
            c.endheaders(body)
            r = c.getresponse()
            data = r.read()
            return r.status, dict(r.getheaders()), data
        except (TimeoutError, OSError) as exc:
            if isinstance(exc, TimeoutError) or "timed out" in str(exc):
                raise TimeoutError(str(exc)) from None
            raise
        finally:
            c.close()

    def stop(self):
        core.kill_group(self.p.pid)
        try:
            self.p.wait(5)
        except subprocess.TimeoutExpired:
            pass


def payload(headers, body):
    """(meta, raw bytes) of a binary answer, un-gzipped when it was sent gzipped."""
    meta = json.loads(headers.get("X-Igavox-Meta", "{}"))
    if headers.get("Content-Encoding") == "gzip":
        body = zlib.decompress(body, wbits=31)
    return meta, body


def judge(srv: Server, cmd: str, expected: str, method, target, body=None, headers=None,
          validate=None, timeout=20.0) -> Outcome:
    """One request's outcome.  ``validate(status, headers, body) -> problem | None``."""
    if not srv.alive():
        return Outcome("traceback", "the server had exited before this request", None, "",
                       "", cmd)
    try:
        status, hdrs, data = srv.request(method, target, body, headers, timeout)
    except TimeoutError:
        return Outcome("hang", f"no answer within {timeout:.0f} s", None, "", "", cmd)
    except OSError as exc:
        return Outcome("traceback", f"connection failed ({exc}); server alive: {srv.alive()}",
                       None, "", "", cmd)
    time.sleep(0.02)
    err = srv.new_err()
    first = f"HTTP {status}"
    text = data[:300].decode("utf-8", "replace")
    msg = _message(data)
    if "Traceback" in err:
        return Outcome("traceback", f"HTTP {status}; server printed "
                       + core.traceback_summary(err), status, first, msg, cmd)
    if not srv.alive():
        return Outcome("traceback", f"HTTP {status}; the server died", status, first, msg, cmd)
    if status >= 500:
        return Outcome("traceback", f"HTTP {status}: {text[:150]}", status, first, msg, cmd)
    if 200 <= status < 300:
        problem = None
        if validate:
            try:
                problem = validate(status, hdrs, data)
            except Exception as exc:
                problem = f"answer unreadable ({type(exc).__name__}: {exc})"
        if expected == "error":
            return Outcome("silent wrong", f"HTTP {status} accepted"
                           + (f"; {problem}" if problem else f": {text[:100]}"), status, first,
                           msg, cmd)
        if problem:
            return Outcome("silent wrong", problem, status, first, msg, cmd)
        return Outcome("ok", "", status, first, msg, cmd)
    flags = []
    if msg is None:
        flags.append("error body is not the documented JSON")
        msg = text[:150]
    elif "\n" in msg.strip():
        flags.append("multi-line message")
    if expected == "ok":
        flags.append("refused a valid request")
    if validate and expected != "ok" and getattr(validate, "on_refusal", False):
        # a refusal can still be the wrong one (a 404 where the path was unsafe)
        try:
            problem = validate(status, hdrs, data)
        except Exception:
            problem = None
        if problem:
            return Outcome("silent wrong", problem, status, first, msg, cmd)
    return Outcome("clear error", "; ".join(flags), status, f"HTTP {status}: {msg[:200]}",
                   msg, cmd, flags)


def _message(data: bytes):
    try:
        obj = json.loads(data)
    except ValueError:
        return None
    if isinstance(obj, dict) and isinstance(obj.get("error"), str):
        return obj["error"]
    return None
