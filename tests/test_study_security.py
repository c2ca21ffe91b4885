"""The rating server and the pages as a stranger would attack them (issue 24), on loopback only.

``PROBES`` is the catalogue of hostile requests (docs/bad_inputs.md's second table is written
from it by ``docs/bad_inputs_table.py``): each gets its status and a one-line JSON error naming
the fault, changes nothing in the database, and the server goes on serving. Beside it: rater
tokens and invitation links, the bind address, socket timeouts, a burst load test, a ``kill -9``
mid-burst, escaping in report.md, links in pages and Markdown, and clips whose frame count and
size say nothing of the method. The study here is written by hand (no checkpoint, no torch), so
the whole file runs in seconds.
"""

from __future__ import annotations

import io
import json
import os
import random
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageDraw

from sgm.study import server as srv_mod
from sgm.gif import PAD_MIN, pad_to_one_size, padding, write_gif
from sgm.safety import defuse_links, md_text, safe_href

REPO = Path(__file__).resolve().parents[1]
METHODS = ("ModelA", "ModelB", "GT")
CONDITIONS = 4


@dataclass
class Probe:
    kind: str                 # identity | origin | body | files | errors
    what: str                 # the probe in words (docs/bad_inputs.md)
    request: str              # "METHOD /path"; {clip} is a clip id, {scene} a scene token
    status: int               # the answer's status
    names: str                # what the one-line error must contain
    body: str | None = None   # the raw body ({clip} filled in)
    headers: dict[str, str] = field(default_factory=dict)  # {alice} / {bob}: those raters' tokens
    setup: str = ""           # a change to the study copy or server first (see ``_setup``)


POST_JSON = {"Content-Type": "application/json"}
RATE = '{"clip": "{clip}", "scene": 3, "motion": 4}'
PROBES = [
    # ---- who is rating -------------------------------------------------------------------------
    Probe("identity", "read a rater's scores by name, without a token", "GET /api/session?rater=alice", 401,
          "a rater token is required"),
    Probe("identity", "a made-up token", "GET /api/session", 401, "unknown rater token",
          headers={"X-Rater-Token": "A" * 32}),
    Probe("identity", "take over a name in another case and spacing", "POST /api/login", 403,
          "the name 'alice' is taken", body='{"rater": "  ALICE "}', headers=POST_JSON),
    Probe("identity", "take over a name with another rater's token", "POST /api/login", 403,
          "the name 'alice' is taken", body='{"rater": "alice"}', headers={**POST_JSON, "X-Rater-Token": "{bob}"}),
    Probe("identity", "rate for another rater with one's own token", "POST /api/rate", 403,
          "this token is 'bob''s", body='{"rater": "alice", "clip": "{clip}", "scene": 1, "motion": 1}',
          headers={**POST_JSON, "X-Rater-Token": "{bob}"}),
    Probe("identity", "rate without a token", "POST /api/rate", 401, "a rater token is required", body=RATE,
          headers=POST_JSON),
    Probe("identity", "a new name on a study served --invite-only", "POST /api/login", 403, "by invitation only",
          body='{"rater": "mallory"}', headers=POST_JSON, setup="invite_only"),
    # ---- where the request comes from ------------------------------------------------------------
    Probe("origin", "a Host header of another site (DNS rebinding)", "GET /api/study", 403,
          "Host 'evil.example:{port}' is not this server's address", headers={"Host": "evil.example:{port}"}),
    Probe("origin", "no Host header", "GET /", 403, "Host '' is not this server's address", headers={"Host": ""}),
    Probe("origin", "a post from a page of another origin", "POST /api/rate", 403, "only this server's own page",
          body=RATE, headers={**POST_JSON, "X-Rater-Token": "{alice}", "Origin": "http://evil.example"}),
    # ---- bodies --------------------------------------------------------------------------------
    Probe("body", "a form post (any web page can send one)", "POST /api/rate", 415, "Content-Type: application/json",
          body="clip={clip}&scene=3&motion=4", headers={"Content-Type": "application/x-www-form-urlencoded",
                                                        "X-Rater-Token": "{alice}"}),
    Probe("body", "JSON sent as text/plain", "POST /api/rate", 415, "Content-Type: application/json", body=RATE,
          headers={"Content-Type": "text/plain", "X-Rater-Token": "{alice}"}),
    Probe("body", "JSON in another charset", "POST /api/rate", 415, "(UTF-8)", body=RATE,
          headers={"Content-Type": "application/json; charset=latin-1", "X-Rater-Token": "{alice}"}),
    Probe("body", "a 2040-deep nested array (4 KB)", "POST /api/rate", 400, "nested too deeply",
          body="[" * 2040 + "]" * 2040, headers={**POST_JSON, "X-Rater-Token": "{alice}"}),
    Probe("body", "a field nested 2000 deep", "POST /api/rate", 400, "nested too deeply",
          body='{"clip": ' + "[" * 2000 + "]" * 2000 + "}", headers={**POST_JSON, "X-Rater-Token": "{alice}"}),
    Probe("body", "a 500-deep nested array", "POST /api/rate", 400, "must be a JSON object",
          body="[" * 500 + "]" * 500, headers={**POST_JSON, "X-Rater-Token": "{alice}"}),
    Probe("body", "truncated JSON", "POST /api/login", 400, "the request body is not JSON", body='{"rater": "al',
          headers=POST_JSON),
    Probe("body", "bytes that are not UTF-8", "POST /api/login", 400, "the request body is not JSON",
          body="\udcff\udcfe", headers=POST_JSON),
    Probe("body", "a body over 4 KB", "POST /api/login", 413, "at most 4096 bytes", body="[" + "1," * 3000 + "1]",
          headers=POST_JSON),
    Probe("body", "a chunked body", "POST /api/login", 411, "Content-Length, not chunked", body=None,
          headers={**POST_JSON, "Transfer-Encoding": "chunked"}),
    # ---- files ---------------------------------------------------------------------------------
    Probe("files", "a clip replaced by a link to /etc/passwd", "GET /clips/{clip}.gif", 404, "not found: /clips/",
          setup="clip_links_out"),
    Probe("files", "a clip replaced by a text file", "GET /clips/{clip}.gif", 404, "not found: /clips/",
          setup="clip_is_text"),
    Probe("files", "a scene replaced by a link to key.json (inside the folder)", "GET /scenes/{scene}.png", 404,
          "not found: /scenes/", setup="scene_links_key"),
    Probe("files", "a clip file missing", "GET /clips/{clip}.gif", 404, "missing from the study folder",
          setup="clip_missing"),
    Probe("files", "the key, by traversal", "GET /clips/%2e%2e/key.json", 404, "not found"),
    # ---- anything else -------------------------------------------------------------------------
    Probe("errors", "an unsupported method", "PUT /api/rate", 501, "Unsupported method", body=RATE, headers=POST_JSON),
    Probe("errors", "an unexpected error inside a handler", "POST /api/rate", 500, "internal error (ZeroDivisionError)",
          body=RATE, headers={**POST_JSON, "X-Rater-Token": "{alice}"}, setup="rate_raises"),
]


# ---- a hand-made study folder (no checkpoint needed) -------------------------------------------
def _frames(rng, still: bool, n: int = 12) -> list[Image.Image]:
    base = Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).quantize(colors=255)
    pal = (base.getpalette() + [0] * 768)[:768]
    pal[765:768] = [255, 0, 255]
    base.putpalette(pal)
    frames = []
    for t in range(n):
        c = base.copy()
        x = 8 if still else 4 + 2 * t
        ImageDraw.Draw(c).line([(x, 4), (x + 3, 28)], fill=255, width=2)
        frames.append(c)
    return frames


def make_study(root: Path) -> Path:
    """A study folder as ``sgm-study build`` writes it: 4 conditions x 3 methods, padded clips."""
    rng = np.random.default_rng(0)
    root.mkdir(parents=True)
    (root / "clips").mkdir()
    (root / "scenes").mkdir()
    used = iter(f"{i:016x}" for i in rng.permutation(1 << 12)[:64].tolist())
    scenes = [next(used) for _ in range(CONDITIONS)]
    clips = {}
    for w, scene in enumerate(scenes):
        Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(root / "scenes" / f"{scene}.png")
        for m in METHODS:
            clips[next(used)] = {"method": m, "condition": w}
    for c, v in clips.items():
        write_gif(_frames(rng, still=v["method"] != "GT"), root / "clips" / f"{c}.gif", 67)
    pad_to_one_size(sorted((root / "clips").iterdir()))
    order = list(clips)
    random.Random(1).shuffle(order)
    public = {"title": "t", "instructions": "i", "scores": [{"key": "scene", "question": "s?"},
                                                            {"key": "motion", "question": "m?"}],
              "scale_labels": [str(i) for i in range(1, 6)],
              "clips": [{"id": c, "scene": scenes[clips[c]["condition"]]} for c in order]}
    key = {"methods": list(METHODS), "clips": clips, "salt": "00" * 16, "n": CONDITIONS, "split": "test",
           "conditions": [{"scene_token": s} for s in scenes], "revision": "test"}
    (root / "study.json").write_text(json.dumps(public))
    (root / "key.json").write_text(json.dumps(key))
    return root


@pytest.fixture
def study(tmp_path):
    return make_study(tmp_path / "study")


@pytest.fixture
def running(study):
    """A server on loopback with two raters (alice, bob) who hold tokens."""
    server, url = srv_mod.serve_in_thread(study)
    yield _live(server, study)
    server.shutdown()
    server.server_close()


def _live(server, study) -> dict:
    port = server.server_address[1]
    live = {"server": server, "study": study, "port": port, "clips": server.study.clips,
            "scene": sorted(server.study.scene_set)[0]}
    for name in ("alice", "bob"):
        status, body = request(port, "POST", "/api/login", {"rater": name})
        assert status == 200 and body["new"], body
        live[name] = body["token"]
    return live


# ---- raw HTTP (every header under the test's control) -------------------------------------------
def raw(port: int, head: str, body: bytes | None = None, timeout: float = 30) -> tuple[int, dict, bytes]:
    """Send ``head`` (request line and headers, CRLF-joined) and ``body``; (status, headers, body)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(head.encode("utf-8", "surrogateescape") + b"\r\n\r\n" + (body or b""))
        chunks = []
        while chunk := s.recv(65536):
            chunks.append(chunk)
    data = b"".join(chunks)
    if not data:
        raise ConnectionError("the server closed the connection without an answer")
    head_b, _, rest = data.partition(b"\r\n\r\n")
    lines = head_b.decode("latin-1").split("\r\n")
    headers = dict(ln.split(": ", 1) for ln in lines[1:] if ": " in ln)
    return int(lines[0].split()[1]), {k.lower(): v for k, v in headers.items()}, rest


def request(port: int, method: str, path: str, obj=None, token: str | None = None,
            headers: dict[str, str] | None = None) -> tuple[int, dict]:
    """A JSON request the way the page sends it."""
    body = None if obj is None else json.dumps(obj).encode()
    hdrs = {"Host": f"127.0.0.1:{port}", **({"X-Rater-Token": token} if token else {}),
            **({"Content-Type": "application/json", "Content-Length": str(len(body))} if body is not None else {}),
            **(headers or {})}
    head = f"{method} {path} HTTP/1.1\r\n" + "\r\n".join(f"{k}: {v}" for k, v in hdrs.items() if v is not None)
    status, _, data = raw(port, head, body)
    return status, json.loads(data)


def _rows(study: Path) -> list[tuple]:
    conn = sqlite3.connect(study / "ratings.sqlite")
    try:
        return conn.execute("SELECT rater, clip, scene, motion FROM ratings ORDER BY rater, clip").fetchall()
    finally:
        conn.close()


# ---- the catalogue -------------------------------------------------------------------------------
def _setup(probe: Probe, live: dict, monkeypatch) -> None:
    study, clip, scene = live["study"], live["clips"][0], live["scene"]
    if probe.setup == "invite_only":
        monkeypatch.setattr(live["server"].study, "invite_only", True)
    elif probe.setup == "clip_links_out":
        (study / "clips" / f"{clip}.gif").unlink()
        (study / "clips" / f"{clip}.gif").symlink_to("/etc/passwd")
    elif probe.setup == "clip_is_text":
        (study / "clips" / f"{clip}.gif").write_text("root:x:0:0:root:/root:/bin/bash\n")
    elif probe.setup == "scene_links_key":
        (study / "scenes" / f"{scene}.png").unlink()
        (study / "scenes" / f"{scene}.png").symlink_to(study / "key.json")
    elif probe.setup == "clip_missing":
        (study / "clips" / f"{clip}.gif").unlink()
    elif probe.setup == "rate_raises":
        monkeypatch.setattr(live["server"].study, "rate", lambda body, token: 1 / 0)
    else:
        assert not probe.setup, probe.setup


def _fill(text: str, live: dict) -> str:
    """The probe's placeholders ({clip}, {scene}, {port}, {alice}, {bob}) filled in."""
    for k in ("scene", "port", "alice", "bob"):
        text = text.replace("{" + k + "}", str(live[k]))
    return text.replace("{clip}", live["clips"][0])


def _probe_head(probe: Probe, live: dict, body: bytes | None) -> str:
    method, path = probe.request.split(" ", 1)
    headers = {"Host": f"127.0.0.1:{live['port']}"}
    headers.update({k: _fill(v, live) for k, v in probe.headers.items()})
    if body is not None:
        headers["Content-Length"] = str(len(body))
    lines = [f"{method} {_fill(path, live)} HTTP/1.1"] + [f"{k}: {v}" for k, v in headers.items() if v]
    return "\r\n".join(lines)


@pytest.mark.parametrize("probe", PROBES, ids=[f"{p.kind}-{i:02d}" for i, p in enumerate(PROBES)])
def test_probe(probe, running, monkeypatch):
    live = running
    port = live["port"]
    assert request(port, "POST", "/api/rate", {"clip": live["clips"][1], "scene": 2, "motion": 2},
                   token=live["alice"])[0] == 200
    before = _rows(live["study"])
    _setup(probe, live, monkeypatch)
    body = None
    if probe.body is not None:
        body = _fill(probe.body, live).encode("utf-8", "surrogateescape")
    status, headers, data = raw(port, _probe_head(probe, live, body), body)
    assert status == probe.status, (status, data[:300])
    assert headers["content-type"].startswith("application/json")
    err = json.loads(data)["error"]
    assert _fill(probe.names, live) in err and "\n" not in err, err
    monkeypatch.undo()
    assert _rows(live["study"]) == before  # nothing stored, nothing changed
    assert request(port, "GET", "/api/study")[0] == 200  # and the server goes on


def test_the_probes_cover_every_item_of_the_issue_and_are_documented():
    assert {p.kind for p in PROBES} == {"identity", "origin", "body", "files", "errors"}
    assert len(PROBES) >= 25
    sys.path.insert(0, str(REPO / "docs"))
    try:
        from bad_inputs_table import server_table
    finally:
        sys.path.pop(0)
    assert server_table(PROBES) in (REPO / "docs" / "bad_inputs.md").read_text(), \
        "docs/bad_inputs.md is stale: run python docs/bad_inputs_table.py > docs/bad_inputs.md"


# ---- rater tokens ----------------------------------------------------------------------------------
def test_tokens_own_their_ratings_and_names_are_normalised(running):
    live = running
    port, clips = live["port"], live["clips"]
    assert request(port, "POST", "/api/rate", {"clip": clips[0], "scene": 5, "motion": 1}, token=live["alice"]) == (
        200, {"ok": True, "rater": "alice", "clip": clips[0], "scene": 5, "motion": 1, "done": 1, "total": 12})
    # the owner logs in again (other case, spaces, full-width letters): the same rater and token
    for typed in ("alice", " ALICE ", "Ａｌｉｃｅ"):
        status, body = request(port, "POST", "/api/login", {"rater": typed}, token=live["alice"])
        assert status == 200 and body == {"rater": "alice", "token": live["alice"], "new": False}, typed
    # each token reads only its owner's session
    a = request(port, "GET", "/api/session", token=live["alice"])[1]
    b = request(port, "GET", "/api/session", token=live["bob"])[1]
    assert a["rater"] == "alice" and a["ratings"] == {clips[0]: {"scene": 5, "motion": 1}}
    assert b["rater"] == "bob" and b["ratings"] == {} and [c["id"] for c in a["order"]] != [c["id"] for c in b["order"]]
    # a query naming another rater is ignored: the token decides
    assert request(port, "GET", "/api/session?rater=alice", token=live["bob"])[1]["rater"] == "bob"
    # names: runs of spaces folded, case folded; a control character refused
    status, body = request(port, "POST", "/api/login", {"rater": "Carol   Ann"})
    assert status == 200 and body["rater"] == "carol ann"
    assert request(port, "POST", "/api/login", {"rater": "ev\u202eil"})[1]["error"].startswith(
        "rater: the name holds control characters")
    assert _rows(live["study"]) == [("alice", clips[0], 5, 1)]
    raters = sqlite3.connect(live["study"] / "ratings.sqlite").execute("SELECT name, token_sha256 FROM raters").fetchall()
    assert sorted(n for n, _ in raters) == ["alice", "bob", "carol ann"]
    assert all(live[n] not in h for n, h in raters if n in live)  # the database holds hashes only


def test_invitation_links(study, monkeypatch, capsys):
    from sgm.cli.study import main

    monkeypatch.setattr(sys, "argv", ["sgm-study", "invite", str(study), "Ann", "BEN", "--url", "http://127.0.0.1:9/"])
    main()
    out = capsys.readouterr()
    links = dict(line.split("\t") for line in out.out.strip().splitlines())
    assert sorted(links) == ["ann", "ben"] and "their key" in out.err
    tok = {n: re.fullmatch(r"http://127\.0\.0\.1:9/#t=([A-Za-z0-9_-]{32})", u).group(1) for n, u in links.items()}
    server, _ = srv_mod.serve_in_thread(study, invite_only=True)
    port = server.server_address[1]
    try:
        assert request(port, "GET", "/api/session", token=tok["ann"])[1]["rater"] == "ann"
        assert request(port, "POST", "/api/login", {"rater": "Ann"}, token=tok["ann"])[0] == 200
        assert request(port, "POST", "/api/login", {"rater": "Ann"}, token=tok["ben"])[0] == 403
        assert request(port, "POST", "/api/login", {"rater": "zed"})[1]["error"].startswith(
            "this study is by invitation only")
        # a second invitation for a name needs --renew; the old link then stops working
        monkeypatch.setattr(sys, "argv", ["sgm-study", "invite", str(study), "ann"])
        with pytest.raises(SystemExit) as e:
            main()
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.strip() == ("sgm-study: error: rater 'ann' already has a token: add --renew "
                                                     "to replace it (the old link stops working)")
        monkeypatch.setattr(sys, "argv", ["sgm-study", "invite", str(study), "ann", "--renew"])
        main()
        new = capsys.readouterr().out.split("#t=")[1].strip()
        assert request(port, "GET", "/api/session", token=tok["ann"])[0] == 401
        assert request(port, "GET", "/api/session", token=new)[1]["rater"] == "ann"
    finally:
        server.shutdown()
        server.server_close()


# ---- the bind address --------------------------------------------------------------------------------
def test_a_non_loopback_bind_needs_public_and_warns(study, monkeypatch, capsys):
    from sgm.cli.study import main

    assert srv_mod.is_loopback("127.0.0.1") and srv_mod.is_loopback("localhost") and srv_mod.is_loopback("127.3.4.5")
    assert not srv_mod.is_loopback("0.0.0.0") and not srv_mod.is_loopback("") and not srv_mod.is_loopback("10.1.2.3")
    monkeypatch.setattr(sys, "argv", ["sgm-study", "serve", str(study), "--host", "0.0.0.0", "--port", "0"])
    with pytest.raises(SystemExit) as e:
        main()
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.strip() == (
        "sgm-study: error: --host 0.0.0.0 is not a loopback address: any machine that reaches this one could "
        "open the page and rate; add --public to serve it there anyway")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "sgm.cli.study", "serve", str(study), "--host", "0.0.0.0", "--port",
                          "0", "--public", "--allow-host", "study.lab"], stderr=subprocess.PIPE, text=True, env=env)
    try:
        warning, serving = p.stderr.readline(), p.stderr.readline()
    finally:
        p.kill()
        p.wait(10)
    assert warning.startswith("sgm-study: warning: listening on 0.0.0.0:") and "reachable from other machines" in warning
    assert "add --invite-only" in warning and "study.lab:" in warning
    assert serving.startswith("sgm-study: serving ")
    # the names it answers to: the bound one, this machine's, and --allow-host's; never another site's
    hosts = srv_mod.host_names("0.0.0.0", 8000, ["study.lab"])
    assert {"localhost:8000", "127.0.0.1:8000", "study.lab:8000", f"{socket.gethostname().lower()}:8000"} <= hosts
    assert srv_mod.host_names("127.0.0.1", 80) == {"127.0.0.1", "localhost", "127.0.0.1:80", "localhost:80"}


# ---- timeouts, the listen queue, bursts, a kill -9 ------------------------------------------------------
def test_stalled_connections_are_dropped_after_the_socket_timeout(study):
    server, _ = srv_mod.serve_in_thread(study, timeout=0.5)
    port = server.server_address[1]
    try:
        base = threading.active_count()
        stalled = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(40)]
        for s in stalled:
            s.sendall(b"GET /api/study HTTP/1.1\r\n")  # and never the rest
        assert request(port, "GET", "/api/study")[0] == 200  # others are served meanwhile
        t0 = time.monotonic()
        for s in stalled:
            assert s.recv(100) == b""  # closed by the server
        assert time.monotonic() - t0 < 4
        for s in stalled:
            s.close()
        deadline = time.monotonic() + 3
        while threading.active_count() > base and time.monotonic() < deadline:
            time.sleep(0.05)
        assert threading.active_count() <= base
    finally:
        server.shutdown()
        server.server_close()
    assert srv_mod.SOCKET_TIMEOUT == 10 and srv_mod.StudyServer.request_queue_size >= 128


def _post_many(port: int, jobs: list[tuple[str, str, int, int]], tokens: dict[str, str], workers: int):
    """Send every (rater, clip, scene, motion) at once; [(job, status or exception name)]."""
    def one(job):
        rater, clip, sc, mo = job
        try:
            status, body = request(port, "POST", "/api/rate", {"clip": clip, "scene": sc, "motion": mo},
                                   token=tokens[rater])
            return job, status if body.get("ok") or status != 200 else "bad body"
        except (OSError, ValueError) as e:
            return job, type(e).__name__

    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, jobs))


def test_bursts_of_8_raters_x_50_ratings_lose_nothing(running):
    live = running
    port, clips = live["port"], live["clips"]
    tokens = {f"r{i}": request(port, "POST", "/api/login", {"rater": f"r{i}"})[1]["token"] for i in range(8)}
    per_rater, expected, answers = 50, {}, []
    rounds = [range(k, min(k + len(clips), per_rater)) for k in range(0, per_rater, len(clips))]
    t0 = time.monotonic()
    for r, ks in enumerate(rounds):  # a round: every rater rates its clips at once (96 posts in flight)
        jobs = [(rater, clips[k % len(clips)], 1 + (r + i) % 5, 1 + (k * 7 + i) % 5)
                for i, rater in enumerate(tokens) for k in ks]
        answers += _post_many(port, jobs, tokens, workers=len(jobs))
        expected.update({(rater, clip): (sc, mo) for rater, clip, sc, mo in jobs})
    elapsed = time.monotonic() - t0
    failed = [(job, a) for job, a in answers if a != 200]
    assert len(answers) == 8 * per_rater and not failed, failed[:5]
    rows = [r for r in _rows(live["study"]) if r[0] in tokens]
    assert len(rows) == len(expected) == 8 * len(clips)  # one row per (rater, clip) ...
    assert {(r, c): (s, m) for r, c, s, m in rows} == expected  # ... with the last score
    print(f"\nload: {len(answers)} ratings by 8 raters in {len(rounds)} bursts of up to "
          f"{8 * len(clips)} parallel posts: {elapsed:.2f} s, all answered 200")


def _start_server_process(study: Path) -> tuple[subprocess.Popen, int]:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "sgm.cli.study", "serve", str(study), "--port", "0"],
                         stderr=subprocess.PIPE, text=True, env=env)
    line = p.stderr.readline()
    m = re.search(r"at http://127\.0\.0\.1:(\d+)/", line)
    assert m, line
    return p, int(m.group(1))


def test_kill_9_mid_burst_loses_no_acknowledged_rating(study):
    proc, port = _start_server_process(study)
    try:
        tokens = {f"k{i}": request(port, "POST", "/api/login", {"rater": f"k{i}"})[1]["token"] for i in range(16)}
        clips = json.loads((study / "study.json").read_text())["clips"]
        jobs = [(rater, c["id"], 1 + (i + k) % 5, 1 + (i * k) % 5) for i, rater in enumerate(tokens)
                for k, c in enumerate(clips)]  # every (rater, clip) once: 192 posts
        acked: list[tuple] = []
        lock = threading.Lock()

        def rater_loop(mine):
            for job in mine:
                rater, clip, sc, mo = job
                try:
                    status, _ = request(port, "POST", "/api/rate", {"clip": clip, "scene": sc, "motion": mo},
                                        token=tokens[rater], headers=None)
                except (OSError, ValueError):
                    return  # the server is gone: this one and the rest were never acknowledged
                if status == 200:
                    with lock:
                        acked.append(job)

        threads = [threading.Thread(target=rater_loop, args=([j for j in jobs if j[0] == r],)) for r in tokens]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 60
        while len(acked) < 60 and time.monotonic() < deadline:
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)  # mid-burst: 16 posts in flight
        proc.wait(10)
        for t in threads:
            t.join(30)
    finally:
        proc.kill()
        proc.wait(10)
    rows = {(r, c): (s, m) for r, c, s, m in _rows(study)}
    assert 60 <= len(acked) < len(jobs)  # killed before the end
    missing = [j for j in acked if rows.get((j[0], j[1])) != (j[2], j[3])]
    assert not missing, missing[:5]  # every acknowledged rating is in the database, as acknowledged
    assert set(rows) <= {(j[0], j[1]) for j in jobs}
    assert sqlite3.connect(study / "ratings.sqlite").execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    # and a new server on the folder serves the same ratings
    proc, port = _start_server_process(study)
    try:
        s = request(port, "GET", "/api/session", token=tokens["k0"])[1]
        assert s["done"] == sum(1 for r, _ in rows if r == "k0")
    finally:
        proc.kill()
        proc.wait(10)
    print(f"\nkill -9: {len(acked)} acknowledged, {len(rows)} in the database, none lost")


# ---- report.md, pages and Markdown ----------------------------------------------------------------------
HOSTILE = ("<img src=x onerror=alert(1)>", "[click](javascript:alert(document.domain))", "a | b", "**bold**",
           "<script>alert(1)</script>")


def test_report_md_escapes_rater_and_method_names(study):
    from sgm.eval.html import markdown_to_html
    from sgm.study.db import connect, upsert
    from sgm.study.report import study_report

    key = json.loads((study / "key.json").read_text())
    key["methods"][0] = "[m](javascript:x)"
    key["clips"] = {c: dict(v, method="[m](javascript:x)" if v["method"] == "ModelA" else v["method"])
                    for c, v in key["clips"].items()}
    (study / "key.json").write_text(json.dumps(key))
    conn = connect(study / "ratings.sqlite")
    for name in HOSTILE:
        for clip in key["clips"]:
            upsert(conn, name, clip, 3, 4)
    conn.close()
    rep = study_report(study)
    md = (study / "report.md").read_text()
    assert rep["raters"] == len(HOSTILE) and set(rep["per_rater"]) == set(HOSTILE)  # report.json keeps the data
    for bad in ("<img", "<script", "**bold**"):
        assert bad not in md, bad
    assert not re.search(r"(?<!\\)\]\(javascript", md)  # brackets escaped: no link
    assert "&lt;img src=x onerror=alert\\(1\\)&gt;" not in md and "&lt;img src=x onerror=alert(1)&gt;" in md
    table = [ln for ln in md.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert all(len(re.findall(r"(?<!\\)\|", ln)) == 6 for ln in table[:4]), table  # "a | b" breaks no cell
    page = markdown_to_html(md)
    assert "<img" not in page and "<script" not in page and "javascript:" not in re.sub(r">[^<]*<", "><", page)


LINKS = {"x.html": True, "#top": True, "http://example.org/a?b=1&c=2": True, "HTTPS://example.org": True,
         "../up/page.md": True, "?q=1": True, "javascript:alert(1)": False, " JaVaScRiPt:alert(1)": False,
         "java\tscript:alert(1)": False, "java\nscript:alert(1)": False, "\x01javascript:alert(1)": False,
         "data:text/html,<script>alert(1)</script>": False, "vbscript:msgbox": False, "//evil.example": False,
         "/\\evil.example": False, "file:///etc/passwd": False, "mailto:a@b.c": False, "": False}


def test_only_relative_http_and_fragment_links():
    from sgm.eval.html import markdown_to_html

    for url, ok in LINKS.items():
        assert (safe_href(url) is not None) == ok, repr(url)
    html = markdown_to_html("[a](javascript:alert(document.domain)) [b](JAVASCRIPT:x) [c](data:text/html,x) "
                            "[d](https://example.org/?a=1&b=2) [e](notes.html#x) [f](//evil.example)")
    assert re.findall(r'href="([^"]*)"', html) == ["https://example.org/?a=1&amp;b=2", "notes.html#x"]
    md = defuse_links("[a](javascript:alert(1)) ![i](data:image/png,x) <javascript:alert(1)> <https://ok.example>\n"
                      "[ref]: javascript:alert(1)\n<a href='javascript:x'>a</a> <img src=x onerror=y> [ok](table.md)")
    assert not re.search(r"(?<!\\)\]\((javascript|data):", md) and "<javascript:" not in md
    assert "\n[ref]:" not in md and "<a href='javascript" not in md and "<img src=x" not in md
    assert "<https://ok.example>" in md and "[ok](table.md)" in md
    assert md_text("a|b [x](y) <i>") == "a\\|b \\[x\\](y) &lt;i&gt;"


# ---- clips: frame count and size say nothing -----------------------------------------------------------
def test_every_frame_kept_and_every_clip_one_size(tmp_path):
    rng = np.random.default_rng(1)
    moving, still = _frames(rng, still=False), _frames(rng, still=True)
    write_gif(moving, tmp_path / "moving.gif", 67)
    write_gif(still, tmp_path / "still.gif", 67)
    still[0].save(tmp_path / "pillow.gif", save_all=True, append_images=still[1:], duration=67, loop=0)
    assert Image.open(tmp_path / "pillow.gif").n_frames == 1  # Pillow merges a still motion into one frame
    for name, frames in (("moving", moving), ("still", still)):
        im = Image.open(tmp_path / f"{name}.gif")
        assert im.n_frames == len(frames) and im.info["loop"] == 0
        for t, frame in enumerate(frames):
            im.seek(t)
            assert im.info["duration"] == 70
            assert np.array_equal(np.asarray(im.convert("RGB")), np.asarray(frame.convert("RGB"))), (name, t)
    sizes = {p.name: p.stat().st_size for p in tmp_path.glob("[ms]*.gif")}
    assert len(set(sizes.values())) == 2
    target = pad_to_one_size(sorted(tmp_path.glob("[ms]*.gif")))
    assert {p.stat().st_size for p in tmp_path.glob("[ms]*.gif")} == {target}
    for name, frames in (("moving", moving), ("still", still)):  # padded: the same pictures
        im = Image.open(tmp_path / f"{name}.gif")
        im.seek(len(frames) - 1)
        assert np.array_equal(np.asarray(im.convert("RGB")), np.asarray(frames[-1].convert("RGB")))
    assert all(len(padding(n)) == n for n in [PAD_MIN, *range(PAD_MIN + 2, 1200)])


def test_served_clips_of_all_methods_have_one_frame_count_and_size(running):
    live = running
    key = json.loads((live["study"] / "key.json").read_text())
    seen = {}
    for clip in live["clips"]:
        status, headers, data = raw(live["port"], f"GET /clips/{clip}.gif HTTP/1.1\r\nHost: 127.0.0.1:{live['port']}")
        assert status == 200 and headers["content-type"] == "image/gif" and data[:6] == b"GIF89a"
        seen[clip] = (Image.open(io.BytesIO(data)).n_frames, len(data))
    by_method = {m: {seen[c] for c, v in key["clips"].items() if v["method"] == m} for m in METHODS}
    assert len(set.union(*by_method.values())) == 1, by_method  # GT (moving) and models (still) alike


# ---- the page in a browser: the token stays with its rater --------------------------------------------
@pytest.mark.browser
def test_a_second_browser_cannot_take_a_name_but_the_link_resumes(running):
    from browser import require_browser

    require_browser()  # skips (fails in CI) before selenium is imported
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    from browser import chrome, console_errors

    live = running
    url = f"http://127.0.0.1:{live['port']}"
    request(live["port"], "POST", "/api/rate", {"clip": live["clips"][0], "scene": 4, "motion": 4}, token=live["alice"])
    with chrome() as d:
        wait = WebDriverWait(d, 10)
        d.get(url + "/")
        wait.until(EC.visibility_of_element_located((By.ID, "rater"))).send_keys("Alice")
        d.find_element(By.ID, "start").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "error"), "the name 'alice' is taken"))
        d.get("about:blank")
        d.get(url + "/#t=" + live["alice"])  # her own link: her session, and the token leaves the address bar
        wait.until(EC.text_to_be_present_in_element((By.ID, "progress"), "of 12 (1 rated)"))
        assert "#t=" not in d.current_url
        d.find_element(By.ID, "stop").click()
        assert live["alice"] in d.find_element(By.ID, "resume").text
        errors = [e for e in console_errors(d) if "403" not in e]  # the refused login is logged by the browser
        assert errors == []
