"""``sgm-study serve``: the rating page and its JSON API, on the standard library only.

Routes (everything local; the page loads no asset from elsewhere):
- ``GET /`` the page, ``GET /static/<file>`` its script and style (``sgm/study/static``);
- ``GET /clips/<id>.gif``, ``GET /scenes/<token>.png`` a study's files, by their tokens only;
- ``GET /api/study`` title, instructions, questions, scale and the number of clips;
- ``GET /api/session?rater=NAME`` this rater's clip order (a shuffle seeded by the rater's name
  and the study's private salt, so a rater who comes back gets the same order) and the scores
  already given: the page resumes at the first clip without one;
- ``POST /api/rate`` ``{"rater", "clip", "scene", "motion"}`` stores (or replaces) one rating.
Bad input gets a 4xx with ``{"error": "<one line>"}``. ``key.json`` is never served.
"""

from __future__ import annotations

import hashlib
import json
import logging
import random
import re
import threading
import unicodedata
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from sgm.study import db
from sgm.study.build import DB, SCORES, check_study, load_key, load_public

log = logging.getLogger("sgm-study")
STATIC = Path(__file__).with_name("static")
STATIC_FILES = {"app.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
TOKEN = re.compile(r"^[0-9a-f]{16}$")
MAX_BODY = 4096
MAX_RATER = 80


class RequestError(Exception):
    """Bad input from the page: an HTTP status and a one-line message."""

    def __init__(self, status: HTTPStatus, message: str):
        super().__init__(message)
        self.status = status


class Study:
    """A study folder as the server sees it: the public manifest, the clip ids, the database."""

    def __init__(self, path: str | Path):
        self.path = check_study(path)
        self.public = load_public(self.path)
        key = load_key(self.path)
        self._salt = str(key["salt"])
        self.clips = [c["id"] for c in self.public["clips"]]
        self.clip_set = set(self.clips)
        self.scene_set = {c["scene"] for c in self.public["clips"]}
        self.scene_of = {c["id"]: c["scene"] for c in self.public["clips"]}
        self.db_path = self.path / DB
        db.connect(self.db_path).close()  # create the table before the first request

    def order(self, rater: str) -> list[str]:
        seed = int.from_bytes(hashlib.sha256(f"{self._salt}\0{rater}".encode()).digest()[:8], "big")
        order = list(self.clips)
        random.Random(seed).shuffle(order)
        return order

    # ---- the API, independent of HTTP (the handler and the tests call these) ------------------
    def info(self) -> dict[str, Any]:
        p = self.public
        return {"title": p["title"], "instructions": p["instructions"], "scores": p["scores"],
                "scale_labels": p["scale_labels"], "clips": len(self.clips)}

    def session(self, rater: Any) -> dict[str, Any]:
        rater = check_rater(rater)
        conn = db.connect(self.db_path)
        try:
            done = db.ratings_of(conn, rater)
        finally:
            conn.close()
        done = {c: s for c, s in done.items() if c in self.clip_set}
        order = self.order(rater)
        return {"rater": rater, "order": [{"id": c, "scene": self.scene_of[c]} for c in order], "ratings": done,
                "done": len(done), "total": len(order)}

    def rate(self, body: Any) -> dict[str, Any]:
        if not isinstance(body, dict):
            raise RequestError(HTTPStatus.BAD_REQUEST, "the request body must be a JSON object "
                                                       "{rater, clip, scene, motion}")
        rater = check_rater(body.get("rater"))
        clip = body.get("clip")
        if not isinstance(clip, str) or not clip:
            raise RequestError(HTTPStatus.BAD_REQUEST, "clip is required: the id of the clip rated")
        if clip not in self.clip_set:
            raise RequestError(HTTPStatus.NOT_FOUND, f"unknown clip {clip[:40]!r}: not a clip of this study")
        scores = {k: check_score(k, body.get(k)) for k in SCORES}
        unknown = sorted(set(body) - {"rater", "clip", *SCORES})
        if unknown:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"unknown field(s) {', '.join(unknown)[:80]}: send rater, clip, "
                                                       f"{', '.join(SCORES)}")
        conn = db.connect(self.db_path)
        try:
            db.upsert(conn, rater, clip, scores["scene"], scores["motion"])
            done = len([c for c in db.ratings_of(conn, rater) if c in self.clip_set])
        finally:
            conn.close()
        return {"ok": True, "rater": rater, "clip": clip, **scores, "done": done, "total": len(self.clips)}


def check_rater(rater: Any) -> str:
    """A rater's name: required, at most ``MAX_RATER`` characters, no control characters."""
    if rater is None or (isinstance(rater, str) and not rater.strip()):
        raise RequestError(HTTPStatus.BAD_REQUEST, "rater is required: enter your name")
    if not isinstance(rater, str):
        raise RequestError(HTTPStatus.BAD_REQUEST, "rater must be a name (text)")
    rater = unicodedata.normalize("NFC", rater.strip())
    if len(rater) > MAX_RATER:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"rater: a name of at most {MAX_RATER} characters, please")
    if any(unicodedata.category(ch).startswith("C") for ch in rater):
        raise RequestError(HTTPStatus.BAD_REQUEST, "rater: the name holds control characters")
    return rater


def check_score(key: str, value: Any) -> int:
    if value is None:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"{key} is required: a score from 1 to 5")
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 5:
        shown = json.dumps(value)[:20]
        raise RequestError(HTTPStatus.BAD_REQUEST, f"{key} must be a whole number from 1 to 5, got {shown}")
    return int(value)


def make_handler(study: Study) -> type[BaseHTTPRequestHandler]:
    page = (STATIC / "index.html").read_bytes()

    class Handler(BaseHTTPRequestHandler):
        server_version = "sgm-study"
        sys_version = ""

        def log_message(self, format: str, *args) -> None:  # noqa: A002 (the base class's name)
            log.debug("%s %s", self.address_string(), format % args)

        def _send(self, status: int, body: bytes, ctype: str, cache: bool = False) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _json(self, status: int, obj: Any) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json; charset=utf-8")

        def _file(self, path: Path, ctype: str) -> None:
            self._send(HTTPStatus.OK, path.read_bytes(), ctype, cache=True)

        def _not_found(self, what: str) -> None:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"not found: {what[:80]}"})

        def do_HEAD(self) -> None:
            self.do_GET()

        def do_GET(self) -> None:
            url = urlsplit(self.path)
            parts = url.path.split("/")[1:]
            try:
                if url.path in ("/", "/index.html"):
                    return self._send(HTTPStatus.OK, page, "text/html; charset=utf-8")
                if len(parts) == 2 and parts[0] == "static" and parts[1] in STATIC_FILES:
                    return self._file(STATIC / parts[1], STATIC_FILES[parts[1]])
                if len(parts) == 2 and parts[0] == "clips" and parts[1].endswith(".gif") \
                        and parts[1][:-4] in study.clip_set and TOKEN.match(parts[1][:-4]):
                    return self._file(study.path / "clips" / parts[1], "image/gif")
                if len(parts) == 2 and parts[0] == "scenes" and parts[1].endswith(".png") \
                        and parts[1][:-4] in study.scene_set and TOKEN.match(parts[1][:-4]):
                    return self._file(study.path / "scenes" / parts[1], "image/png")
                if url.path == "/api/study":
                    return self._json(HTTPStatus.OK, study.info())
                if url.path == "/api/session":
                    rater = parse_qs(url.query).get("rater", [None])[0]
                    return self._json(HTTPStatus.OK, study.session(rater))
                if url.path == "/favicon.ico":
                    return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
                return self._not_found(url.path)
            except RequestError as e:
                return self._json(e.status, {"error": str(e)})

        def do_POST(self) -> None:
            url = urlsplit(self.path)
            if url.path != "/api/rate":
                return self._not_found(url.path)
            try:
                length = int(self.headers.get("Content-Length") or 0)
            except ValueError:
                length = -1
            if length < 0 or length > MAX_BODY:
                return self._json(HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                                  {"error": f"the request body must be at most {MAX_BODY} bytes of JSON"})
            raw = self.rfile.read(length)
            try:
                body = json.loads(raw.decode("utf-8")) if raw else None
            except (UnicodeDecodeError, json.JSONDecodeError):
                return self._json(HTTPStatus.BAD_REQUEST, {"error": "the request body is not JSON"})
            try:
                return self._json(HTTPStatus.OK, study.rate(body))
            except RequestError as e:
                return self._json(e.status, {"error": str(e)})

    return Handler


def make_server(study: str | Path, host: str = "127.0.0.1", port: int = 8000) -> ThreadingHTTPServer:
    """A threaded server for ``study`` (port 0: any free port; see ``server.server_address``)."""
    s = Study(study)
    server = ThreadingHTTPServer((host, int(port)), make_handler(s))
    server.daemon_threads = True
    server.study = s  # type: ignore[attr-defined]
    return server


def serve_in_thread(study: str | Path, host: str = "127.0.0.1", port: int = 0) -> tuple[ThreadingHTTPServer, str]:
    """Start a server in a daemon thread; returns it and its base URL (stop with ``shutdown()``)."""
    server = make_server(study, host, port)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    h, p = server.server_address[:2]
    return server, f"http://{h}:{p}"
