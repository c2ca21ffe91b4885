"""``sgm-study serve``: the rating page and its JSON API, on the standard library only.

Routes (everything local; the page loads no asset from elsewhere):
- ``GET /`` the page, ``GET /static/<file>`` its script and style (``sgm/study/static``);
- ``GET /clips/<id>.gif``, ``GET /scenes/<token>.png`` a study's files, by their tokens only,
  when the resolved file lies inside the study folder and starts with the GIF / PNG signature;
- ``GET /api/study`` title, instructions, questions, scale and the number of clips;
- ``POST /api/login`` ``{"rater": NAME}``: the rater's token. A new name gets a fresh token
  (unless the study is served ``invite_only``); a name already taken only with its own token in
  the ``X-Rater-Token`` header (the page keeps it in the browser; ``sgm-study invite`` makes links);
- ``GET /api/session`` (``X-Rater-Token``) the token owner's clip order (a shuffle seeded by the
  name and the study's private salt, the same on every visit) and the scores given so far;
- ``POST /api/rate`` ``{"clip", "scene", "motion"}`` (``X-Rater-Token``) stores or replaces one
  rating of the token's owner, and answers only after it was committed.

Who may talk to it: the ``Host`` header must name the bound address (a web page on another
origin that rebinds its DNS name to 127.0.0.1 sends its own name), an ``Origin`` header must be
this server's, and bodies must be ``application/json`` (a form or ``text/plain`` post, which any
web page may send without asking, is refused; JSON and the token header need a CORS preflight,
which is never granted). Every answer to bad input is ``{"error": "<one line>"}`` with a 4xx
status, anything unexpected a JSON 500 (logged; the server goes on). ``key.json`` is never served.
"""

from __future__ import annotations

import hashlib
import ipaddress
import json
import logging
import random
import re
import secrets
import socket
import sqlite3
import threading
import unicodedata
from contextlib import contextmanager
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator
from urllib.parse import urlsplit

from sgm.study import db
from sgm.study.build import DB, SCORES, check_study, load_key, load_public

log = logging.getLogger("sgm-study")
STATIC = Path(__file__).with_name("static")
STATIC_FILES = {"app.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
TOKEN = re.compile(r"^[0-9a-f]{16}$")
RATER_TOKEN = re.compile(r"^[A-Za-z0-9_-]{16,64}$")
TOKEN_HEADER = "X-Rater-Token"
MAX_BODY = 4096
MAX_RATER = 80
#: seconds a connection may stay silent before the server drops it (stalled clients hold threads)
SOCKET_TIMEOUT = 10.0
#: the listen backlog: a burst of posts waits here instead of being reset (socketserver's default: 5)
LISTEN_QUEUE = 256
#: what a study file must start with to be served under its type
SIGNATURES = {"gif": (b"GIF87a", b"GIF89a"), "png": (b"\x89PNG\r\n\x1a\n",)}
FOLDERS = {"clips": ("gif", "image/gif"), "scenes": ("png", "image/png")}


class RequestError(ValueError):
    """Bad input from the page: an HTTP status and a one-line message."""

    def __init__(self, status: HTTPStatus, message: str):
        super().__init__(message)
        self.status = status


class Study:
    """A study folder as the server sees it: the public manifest, the clip ids, the database."""

    def __init__(self, path: str | Path, invite_only: bool = False):
        self.path = check_study(path)
        self.root = self.path.resolve()
        self.invite_only = bool(invite_only)
        self.public = load_public(self.path)
        key = load_key(self.path)
        self._salt = str(key["salt"])
        self.clips = [c["id"] for c in self.public["clips"]]
        self.clip_set = set(self.clips)
        self.scene_set = {c["scene"] for c in self.public["clips"]}
        self.scene_of = {c["id"]: c["scene"] for c in self.public["clips"]}
        self.db_path = self.path / DB
        db.connect(self.db_path).close()  # create the tables before the first request

    def order(self, rater: str) -> list[str]:
        seed = int.from_bytes(hashlib.sha256(f"{self._salt}\0{rater}".encode()).digest()[:8], "big")
        order = list(self.clips)
        random.Random(seed).shuffle(order)
        return order

    @contextmanager
    def _db(self) -> Iterator[sqlite3.Connection]:
        """A connection per request (threads come and go with connections), always closed."""
        conn = db.connect(self.db_path, create=False)
        try:
            yield conn
        finally:
            conn.close()

    # ---- the API, independent of HTTP (the handler and the tests call these) ------------------
    def info(self) -> dict[str, Any]:
        p = self.public
        return {"title": p["title"], "instructions": p["instructions"], "scores": p["scores"],
                "scale_labels": p["scale_labels"], "clips": len(self.clips), "invite_only": self.invite_only}

    def owner(self, token: str | None) -> str:
        """The rater a token belongs to; 401 without a (known) token."""
        if not token:
            raise RequestError(HTTPStatus.UNAUTHORIZED, f"a rater token is required ({TOKEN_HEADER} header): "
                                                        "start from the page with your name, or open your link")
        name = None
        if RATER_TOKEN.match(token):
            with self._db() as conn:
                name = db.rater_of(conn, token)
        if name is None:
            raise RequestError(HTTPStatus.UNAUTHORIZED, "unknown rater token: start again from the page with "
                                                        "your name, or ask for a new link")
        return name

    def login(self, body: Any, token: str | None) -> dict[str, Any]:
        """A rater's token: a new one for a new name, the same one for its owner; 403 otherwise.

        Ratings saved before raters had tokens (a name with no row in ``raters``) belong to the
        first login with that name."""
        if not isinstance(body, dict) or set(body) - {"rater"}:
            raise RequestError(HTTPStatus.BAD_REQUEST, "the request body must be a JSON object {rater}")
        name = normalise_rater(body.get("rater"))
        with self._db() as conn:
            if token and RATER_TOKEN.match(token) and db.rater_of(conn, token) == name:
                return {"rater": name, "token": token, "new": False}
            if not self.invite_only:
                fresh = new_token()
                if db.add_rater(conn, name, fresh, "visit"):
                    return {"rater": name, "token": fresh, "new": True}
            elif not db.has_rater(conn, name):
                raise RequestError(HTTPStatus.FORBIDDEN, "this study is by invitation only: open the link you "
                                                         "were given (sgm-study invite)")
        raise RequestError(HTTPStatus.FORBIDDEN, f"the name {name!r} is taken: go on in the browser where you "
                                                 "started (or with your link), or choose another name")

    def invite(self, names: Iterable[Any], renew: bool = False) -> dict[str, str]:
        """A token per rater name (``sgm-study invite``); a name that has one only with ``renew``."""
        wanted = [normalise_rater(n) for n in names]
        out: dict[str, str] = {}
        with self._db() as conn:
            taken = [n for n in wanted if db.has_rater(conn, n)]
            if taken and not renew:
                raise ValueError(f"rater {taken[0]!r} already has a token: add --renew to replace it "
                                 "(the old link stops working)")
            for name in wanted:
                out[name] = new_token()
                if not db.add_rater(conn, name, out[name], "invite"):
                    db.renew_token(conn, name, out[name])
        return out

    def session(self, token: str | None) -> dict[str, Any]:
        rater = self.owner(token)
        with self._db() as conn:
            done = db.ratings_of(conn, rater)
        done = {c: s for c, s in done.items() if c in self.clip_set}
        order = self.order(rater)
        return {"rater": rater, "order": [{"id": c, "scene": self.scene_of[c]} for c in order], "ratings": done,
                "done": len(done), "total": len(order)}

    def rate(self, body: Any, token: str | None) -> dict[str, Any]:
        if not isinstance(body, dict):
            raise RequestError(HTTPStatus.BAD_REQUEST, "the request body must be a JSON object {clip, scene, motion}")
        rater = self.owner(token)
        if "rater" in body and normalise_rater(body["rater"]) != rater:
            raise RequestError(HTTPStatus.FORBIDDEN, f"this token is {rater!r}'s: it rates for no one else")
        clip = body.get("clip")
        if not isinstance(clip, str) or not clip:
            raise RequestError(HTTPStatus.BAD_REQUEST, "clip is required: the id of the clip rated")
        if clip not in self.clip_set:
            raise RequestError(HTTPStatus.NOT_FOUND, f"unknown clip {clip[:40]!r}: not a clip of this study")
        scores = {k: check_score(k, body.get(k)) for k in SCORES}
        unknown = sorted(set(body) - {"rater", "clip", *SCORES})
        if unknown:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"unknown field(s) {', '.join(unknown)[:80]}: send clip, "
                                                       f"{', '.join(SCORES)}")
        with self._db() as conn:
            db.upsert(conn, rater, clip, scores["scene"], scores["motion"])  # committed when it returns
            done = len([c for c in db.ratings_of(conn, rater) if c in self.clip_set])
        return {"ok": True, "rater": rater, "clip": clip, **scores, "done": done, "total": len(self.clips)}

    def file(self, folder: str, name: str) -> tuple[bytes, str]:
        """A clip or scene by its token, only from inside the study folder and with its signature.

        A study folder may come from someone else: a clip replaced by a link to ``/etc/passwd``
        resolves outside the folder, a text file named ``.gif`` lacks the signature."""
        ext, ctype = FOLDERS[folder]
        token = name[:-len(ext) - 1]
        known = self.clip_set if folder == "clips" else self.scene_set
        if not name.endswith("." + ext) or not TOKEN.match(token) or token not in known:
            raise RequestError(HTTPStatus.NOT_FOUND, f"not found: /{folder}/{name[:40]}")
        path = (self.root / folder / name).resolve()
        if not path.is_relative_to(self.root):
            log.warning("refused /%s/%s: it resolves to %s, outside the study folder", folder, name, path)
            raise RequestError(HTTPStatus.NOT_FOUND, f"not found: /{folder}/{name}")
        if not path.is_file():
            log.warning("/%s/%s is missing from the study folder %s", folder, name, self.root)
            raise RequestError(HTTPStatus.NOT_FOUND, f"not found: /{folder}/{name} (missing from the study folder)")
        data = path.read_bytes()
        if not data.startswith(SIGNATURES[ext]):
            log.warning("refused /%s/%s: not a %s file", folder, name, ext.upper())
            raise RequestError(HTTPStatus.NOT_FOUND, f"not found: /{folder}/{name}")
        return data, ctype


def new_token() -> str:
    return secrets.token_urlsafe(24)


def normalise_rater(rater: Any) -> str:
    """A rater's name as its identity: required, at most ``MAX_RATER`` characters, no control
    characters; compatibility forms, case and runs of spaces folded (``ALICE`` is ``alice``)."""
    if rater is None or (isinstance(rater, str) and not rater.strip()):
        raise RequestError(HTTPStatus.BAD_REQUEST, "rater is required: enter your name")
    if not isinstance(rater, str):
        raise RequestError(HTTPStatus.BAD_REQUEST, "rater must be a name (text)")
    if any(unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co", "Cn") for ch in rater):
        raise RequestError(HTTPStatus.BAD_REQUEST, "rater: the name holds control characters")
    name = unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", rater).casefold())
    name = " ".join(name.split())
    if len(name) > MAX_RATER:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"rater: a name of at most {MAX_RATER} characters, please")
    return name


def check_score(key: str, value: Any) -> int:
    if value is None:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"{key} is required: a score from 1 to 5")
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 5:
        shown = json.dumps(value)[:20]
        raise RequestError(HTTPStatus.BAD_REQUEST, f"{key} must be a whole number from 1 to 5, got {shown}")
    return int(value)


def parse_json(raw: bytes) -> Any:
    """The body as JSON; a 400 for anything unparseable, nested too deep included."""
    try:
        return json.loads(raw.decode("utf-8")) if raw else None
    except (UnicodeDecodeError, ValueError):
        raise RequestError(HTTPStatus.BAD_REQUEST, "the request body is not JSON") from None
    except RecursionError:  # json's scanner recurses per nesting level
        raise RequestError(HTTPStatus.BAD_REQUEST, "the request body is not JSON a rating can be: "
                                                   "nested too deeply") from None


def one_line(text: str, limit: int = 200) -> str:
    return " ".join(str(text).split())[:limit]


class Handler(BaseHTTPRequestHandler):
    """One request of the rating page; ``make_handler`` binds it to a study and its addresses."""

    server_version = "sgm-study"
    sys_version = ""
    timeout = SOCKET_TIMEOUT  # StreamRequestHandler sets it on the socket
    study: Study
    hosts: frozenset[str]
    page: bytes

    def log_message(self, format: str, *args) -> None:  # noqa: A002 (the base class's name)
        log.debug("%s %s", self.address_string(), format % args)

    def _send(self, status: int, body: bytes, ctype: str, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Referrer-Policy", "no-referrer")
        if ctype.startswith("text/html"):
            self.send_header("Content-Security-Policy", "default-src 'self'; img-src 'self' data:; "
                                                        "frame-ancestors 'none'; form-action 'none'")
        self.end_headers()
        self._answered = True
        if getattr(self, "command", None) != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: Any) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json; charset=utf-8")

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """http.server's own errors (bad request line, unknown method, headers too long) as JSON."""
        self.close_connection = True
        text = message or self.responses.get(code, ("error",))[0]
        try:
            self._json(code, {"error": one_line(text)})
        except OSError:
            pass

    # ---- who may ask ---------------------------------------------------------------------------
    def _check_origin(self) -> None:
        host = (self.headers.get("Host") or "").strip().lower()
        if host not in self.hosts:
            raise RequestError(HTTPStatus.FORBIDDEN, f"Host {one_line(host, 60)!r} is not this server's address "
                                                     f"({sorted(self.hosts)[0]}): open the page by that address")
        origin = self.headers.get("Origin")
        if origin is not None and origin.strip().lower() not in {f"http://{h}" for h in self.hosts}:
            raise RequestError(HTTPStatus.FORBIDDEN, f"requests from the page at {one_line(origin, 60)!r} are "
                                                     "refused: only this server's own page may send them")

    def _body(self) -> Any:
        if self.headers.get_content_type() != "application/json" or \
                (self.headers.get_content_charset() or "utf-8").lower() not in ("utf-8", "utf8"):
            raise RequestError(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send the body as Content-Type: "
                                                                  "application/json (UTF-8)")
        if self.headers.get("Transfer-Encoding"):
            raise RequestError(HTTPStatus.LENGTH_REQUIRED, "send the body with a Content-Length, not chunked")
        length = self._length()
        if length < 0 or length > MAX_BODY:
            self._drain(length)
            raise RequestError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                               f"the request body must be at most {MAX_BODY} bytes of JSON")
        return parse_json(self.rfile.read(length))

    def _length(self) -> int:
        """The Content-Length (0 when absent), -1 when it is not a number."""
        try:
            return int(self.headers.get("Content-Length") or 0)
        except ValueError:
            return -1

    def _drain(self, length: int) -> None:
        """Read (and drop) some of a refused body, so that closing does not reset the answer."""
        try:
            self.rfile.read(min(max(length, 0), 1 << 20))
        except OSError:
            pass

    def _token(self) -> str | None:
        return (self.headers.get(TOKEN_HEADER) or "").strip() or None

    # ---- routes --------------------------------------------------------------------------------
    def _get(self) -> None:
        url = urlsplit(self.path)
        parts = url.path.split("/")[1:]
        if url.path in ("/", "/index.html"):
            return self._send(HTTPStatus.OK, self.page, "text/html; charset=utf-8")
        if len(parts) == 2 and parts[0] == "static" and parts[1] in STATIC_FILES:
            return self._send(HTTPStatus.OK, (STATIC / parts[1]).read_bytes(), STATIC_FILES[parts[1]], cache=True)
        if len(parts) == 2 and parts[0] in FOLDERS:
            data, ctype = self.study.file(parts[0], parts[1])
            return self._send(HTTPStatus.OK, data, ctype, cache=True)
        if url.path == "/api/study":
            return self._json(HTTPStatus.OK, self.study.info())
        if url.path == "/api/session":
            return self._json(HTTPStatus.OK, self.study.session(self._token()))
        if url.path == "/favicon.ico":
            return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
        raise RequestError(HTTPStatus.NOT_FOUND, f"not found: {url.path[:80]}")

    def _post(self) -> None:
        path = urlsplit(self.path).path
        routes: dict[str, Callable[[Any, str | None], dict[str, Any]]] = {
            "/api/rate": self.study.rate, "/api/login": self.study.login}
        if path not in routes:
            self._drain(self._length())
            raise RequestError(HTTPStatus.NOT_FOUND, f"not found: {path[:80]}")
        body = self._body()
        return self._json(HTTPStatus.OK, routes[path](body, self._token()))

    def _answer(self, route: Callable[[], None]) -> None:
        """Run a route: a RequestError is its 4xx, anything else a JSON 500; the server goes on."""
        self._answered = False
        try:
            self._check_origin()
            route()
        except RequestError as e:
            self._json(e.status, {"error": one_line(str(e))})
        except (ConnectionError, TimeoutError):
            self.close_connection = True  # the client went away: nobody to answer
        except Exception as e:  # noqa: BLE001 (a bug must not leave the request without an answer)
            log.exception("%s %s failed", self.command, self.path[:80])
            self.close_connection = True
            if not self._answered:
                self._json(HTTPStatus.INTERNAL_SERVER_ERROR,
                           {"error": f"internal error ({type(e).__name__}): this request may not have been "
                                     "carried out; the server goes on (its log has the details)"})

    def do_GET(self) -> None:
        self._answer(self._get)

    def do_HEAD(self) -> None:
        self._answer(self._get)

    def do_POST(self) -> None:
        self._answer(self._post)


def make_handler(study: Study, hosts: Iterable[str], timeout: float = SOCKET_TIMEOUT) -> type[Handler]:
    """The handler class of one study, answering only to ``hosts`` (``Host`` header values)."""
    return type("StudyHandler", (Handler,), {"study": study, "hosts": frozenset(h.lower() for h in hosts),
                                             "page": (STATIC / "index.html").read_bytes(), "timeout": timeout})


class StudyServer(ThreadingHTTPServer):
    """A thread per connection; a deep listen queue so that bursts wait instead of being reset."""

    request_queue_size = LISTEN_QUEUE
    daemon_threads = True
    study: Study


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or a name) reaches this machine only."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback for i in infos)


def host_names(host: str, port: int, extra: Iterable[str] = ()) -> set[str]:
    """The ``Host`` header values this server answers to: its bound address and, for loopback,
    ``localhost``; for a wildcard bind also this machine's names and addresses; plus ``extra``."""
    names = {host, *extra}
    if is_loopback(host) or host in ("", "0.0.0.0"):
        names |= {"localhost", "127.0.0.1"}
    if host in ("", "0.0.0.0"):
        names.discard("")
        names.discard("0.0.0.0")
        for name in (socket.gethostname(), socket.getfqdn()):
            names.add(name)
            try:
                names.update(socket.gethostbyname_ex(name)[2])
            except OSError:
                pass
    names = {n.lower() for n in names if n}
    return names | {f"{n}:{port}" for n in names} if port == 80 else {f"{n}:{port}" for n in names}


def make_server(study: str | Path, host: str = "127.0.0.1", port: int = 8000, *, public: bool = False,
                invite_only: bool = False, allow_hosts: Iterable[str] = (),
                timeout: float = SOCKET_TIMEOUT) -> StudyServer:
    """A threaded server for ``study`` (port 0: any free port; see ``server.server_address``).

    A non-loopback ``host`` lets other machines rate: it needs ``public=True`` (``--public``)."""
    if not is_loopback(host) and not public:
        raise ValueError(f"--host {host or '(all)'} is not a loopback address: any machine that reaches this one "
                         "could open the page and rate; add --public to serve it there anyway")
    s = Study(study, invite_only=invite_only)
    server = StudyServer((host, int(port)), Handler)  # bound now: the port is known below
    bound_port = server.server_address[1]
    server.RequestHandlerClass = make_handler(s, host_names(host, bound_port, allow_hosts), timeout)
    server.study = s
    return server


def serve_in_thread(study: str | Path, host: str = "127.0.0.1", port: int = 0,
                    **kwargs: Any) -> tuple[StudyServer, str]:
    """Start a server in a daemon thread; returns it and its base URL (stop with ``shutdown()``)."""
    server = make_server(study, host, port, **kwargs)
    threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    h, p = server.server_address[:2]
    return server, f"http://{h}:{p}"
