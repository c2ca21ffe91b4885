"""sgm-study: blinding of the built study, the rating API and its database, Table 5 and
Krippendorff's alpha, and one rater in a real headless browser."""

import json
import sqlite3
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from collections import Counter

import numpy as np
import pytest
from PIL import Image

from browser import chrome, console_errors, images_loaded
from sgm.cli.study import _compose, main
from sgm.study.alpha import krippendorff_alpha
from sgm.study.build import build_study
from sgm.study.report import study_report
from sgm.study.server import serve_in_thread

NAMES = ("CSGNbaseline", "FullModelMG")  # distinctive, so that a leak cannot hide in random bytes
N = 3


@pytest.fixture(scope="module")
def study(tiny_synth, tiny_ckpts, tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "s"
    cfg = _compose([f"ckpts=[{','.join(tiny_ckpts[n] for n in NAMES)}]", f"names=[{','.join(NAMES)}]",
                    f"data.root={tiny_synth}", f"n={N}", f"out={out}", "progress=false", "render_size=64"])
    res = build_study(cfg)
    assert res["methods"] == [*NAMES, "GT"] and res["clips"] == 3 * N
    return out


def fresh_copy(study, tmp_path):
    """Each test rates its own copy (no ratings shared between tests)."""
    import shutil

    dst = tmp_path / "study"
    shutil.copytree(study, dst, ignore=shutil.ignore_patterns("ratings.sqlite*"))
    return dst


def _get(url, token=None):
    req = urllib.request.Request(url, headers={"X-Rater-Token": token} if token else {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read(), r.headers.get("Content-Type")
    except urllib.error.HTTPError as e:
        return e.code, e.read(), e.headers.get("Content-Type")


def _post(url, body, raw=None, token=None):
    data = raw if raw is not None else json.dumps(body).encode()
    headers = {"Content-Type": "application/json", **({"X-Rater-Token": token} if token else {})}
    req = urllib.request.Request(url, data=data, headers=headers, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture
def server(study, tmp_path):
    path = fresh_copy(study, tmp_path)
    srv, url = serve_in_thread(path)
    yield path, url
    srv.shutdown()
    srv.server_close()


# ---- Krippendorff's alpha ------------------------------------------------------------------
def test_alpha_hand_computed_case():
    # units (1,2), (3,3), (1,1), two coders. Coincidences: o_11 = 2, o_12 = o_21 = 1, o_33 = 2;
    # n_1 = 3, n_2 = 1, n_3 = 2, n = 6.
    # interval: D_o = 2 * 1 / 6 = 1/3; D_e = 2 (3*1*1 + 3*2*4 + 1*2*1) / 30 = 58/30; alpha = 1 - 10/58
    # ordinal: d(1,2) = (3 + 1 - 2)^2 = 4, d(2,3) = (1 + 2 - 1.5)^2 = 2.25, d(1,3) = (6 - 2.5)^2 = 12.25;
    #          D_o = 2 * 4 / 6 = 4/3; D_e = 2 (3*1*4 + 3*2*12.25 + 1*2*2.25) / 30 = 6; alpha = 1 - 2/9
    d = np.array([[1, 2], [3, 3], [1, 1]], dtype=float)
    assert krippendorff_alpha(d, "interval") == pytest.approx(48 / 58)
    assert krippendorff_alpha(d, "ordinal") == pytest.approx(7 / 9)
    assert krippendorff_alpha(d, "nominal") == pytest.approx(1 - (2 / 6) / ((2 * (3 + 6 + 2)) / 30))
    assert krippendorff_alpha(np.array([[1, 1], [2, 2], [5, 5.0]]), "ordinal") == pytest.approx(1.0)


def test_alpha_published_example_with_missing_values():
    # Krippendorff (2011), "Computing Krippendorff's alpha-reliability": 4 coders x 12 units
    n = np.nan
    d = np.array([[1, 2, 3, 3, 2, 1, 4, 1, 2, n, n, n], [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, n, 3],
                  [n, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, n], [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, n]]).T
    assert krippendorff_alpha(d, "nominal") == pytest.approx(0.743, abs=5e-4)
    assert krippendorff_alpha(d, "ordinal") == pytest.approx(0.815, abs=5e-4)
    assert krippendorff_alpha(d, "interval") == pytest.approx(0.849, abs=5e-4)
    # one rater per unit: nothing pairable; everyone agreeing on one value: no expected disagreement
    assert krippendorff_alpha(np.array([[1, n], [n, 2]])) is None
    assert krippendorff_alpha(np.array([[3, 3], [3, 3.0]])) is None


# ---- the built study -------------------------------------------------------------------------
def test_build_is_blinded_and_balanced(study):
    public = json.loads((study / "study.json").read_text())
    key = json.loads((study / "key.json").read_text())
    ids = [c["id"] for c in public["clips"]]
    assert len(ids) == len(set(ids)) == 3 * N
    assert all(len(i) == 16 and set(i) <= set("0123456789abcdef") for i in ids)
    assert sorted(p.stem for p in (study / "clips").iterdir()) == sorted(ids)
    # equal counts: every method once per condition, on the same conditions
    assert Counter(v["method"] for v in key["clips"].values()) == {NAMES[0]: N, NAMES[1]: N, "GT": N}
    for m in (*NAMES, "GT"):
        assert sorted(v["condition"] for v in key["clips"].values() if v["method"] == m) == list(range(N))
    # a clip's scene image is that of its condition, whatever the method
    scene_tok = {w: c["scene_token"] for w, c in enumerate(key["conditions"])}
    assert all(c["scene"] == scene_tok[key["clips"][c["id"]]["condition"]] for c in public["clips"])
    # nothing the page or a rater's browser gets names a method or a checkpoint
    served = [(study / "study.json").read_bytes()] + [p.read_bytes() for d in ("clips", "scenes")
                                                      for p in (study / d).iterdir()]
    from sgm.study.server import STATIC

    served += [p.read_bytes() for p in STATIC.iterdir()]
    for secret in (*NAMES, "ckpt", "csgn", "mdpc"):
        assert not any(secret.encode().lower() in b.lower() for b in served), secret
    assert "GT" not in json.dumps(public) and "method" not in json.dumps(public)
    # the GIFs carry no comment or other text, and all play the 64 frames for the same time; every
    # clip has the same frames (also when a motion stands still) and the same size in bytes
    shape = set()
    for p in (study / "clips").iterdir():
        im = Image.open(p)
        total = 0
        for f in range(im.n_frames):
            im.seek(f)
            total += im.info["duration"]
            assert "comment" not in im.info
        assert abs(total - 1000 * 64 / 30) <= 10 * im.n_frames
        shape.add((im.n_frames, p.stat().st_size))
    assert len(shape) == 1 and next(iter(shape))[0] == 32, shape  # frames 0, 2, ..., 62
    # the shuffled order is not grouped by method: not all clips of a method in one run
    runs = [key["clips"][i]["method"] for i in ids]
    assert not all(runs[k:k + N] == [runs[k]] * N for k in range(0, 3 * N, N))
    # the motions differ between methods for the same condition (the clips are not copies)
    by = {(v["method"], v["condition"]): c for c, v in key["clips"].items()}
    a = np.asarray(Image.open(study / "clips" / f"{by[('GT', 0)]}.gif").convert("RGB"))
    b = np.asarray(Image.open(study / "clips" / f"{by[(NAMES[0], 0)]}.gif").convert("RGB"))
    assert np.abs(a.astype(int) - b).sum() > 0


def test_build_refuses_bad_input_in_one_line(study, tiny_synth, tiny_ckpts, tmp_path, monkeypatch, capsys):
    with pytest.raises(FileExistsError, match="overwrite=true"):
        build_study(_compose([f"ckpts=[{tiny_ckpts[NAMES[0]]}]", f"names=[{NAMES[0]}]", f"data.root={tiny_synth}",
                              f"out={study}", "progress=false"]))
    with pytest.raises(ValueError, match="must name each"):
        build_study(_compose([f"ckpts=[{tiny_ckpts[NAMES[0]]}]", "names=[a,b]", f"data.root={tiny_synth}",
                              f"out={tmp_path / 'x'}", "progress=false"]))
    with pytest.raises(ValueError, match="n=9999"):
        build_study(_compose([f"ckpts=[{tiny_ckpts[NAMES[0]]}]", "names=[a]", f"data.root={tiny_synth}",
                              "n=9999", f"out={tmp_path / 'x'}", "progress=false"]))
    assert not any(tmp_path.iterdir())  # nothing half-written
    r = subprocess.run([sys.executable, "-m", "sgm.cli.study", "build", f"ckpts=[{tmp_path}/none.ckpt]", "names=[a]",
                        f"data.root={tiny_synth}", f"out={tmp_path / 'y'}"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [f"sgm-study: error: ckpt={tmp_path}/none.ckpt "
                                                                    "does not exist"]
    for argv, msg in ((["report", str(tmp_path / "nostudy")], f"study {tmp_path / 'nostudy'} does not exist"),
                      (["serve", str(study), "--port", "-5"], "--port -5: give a port from 0 to 65535"),
                      (["rate"], "'rate' is not a command; choose one of build, serve, invite, report"),
                      (["build", "n"], "'n': give key=value"), (["build", "nosuchkey=1"], "Could not override")):
        monkeypatch.setattr(sys, "argv", ["sgm-study", *argv])
        with pytest.raises(SystemExit) as e:
            main()
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.startswith(f"sgm-study: error: {msg}") and len(err.splitlines()) == 1, err


# ---- the server ----------------------------------------------------------------------------
def test_api_stores_changes_resumes_and_refuses_bad_input(server):
    path, url = server
    status, body, ctype = _get(url + "/api/study")
    info = json.loads(body)
    assert status == 200 and info["clips"] == 3 * N and [s["key"] for s in info["scores"]] == ["scene", "motion"]
    alice = _post(url + "/api/login", {"rater": "alice"})[1]["token"]
    s = json.loads(_get(url + "/api/session", alice)[1])
    order = [c["id"] for c in s["order"]]
    assert s["done"] == 0 and s["total"] == 3 * N and sorted(order) == sorted(
        c["id"] for c in json.loads((path / "study.json").read_text())["clips"])
    first, second = order[0], order[1]
    assert _post(url + "/api/rate", {"clip": first, "scene": 3, "motion": 4}, token=alice) == (
        200, {"ok": True, "rater": "alice", "clip": first, "scene": 3, "motion": 4, "done": 1, "total": 3 * N})
    # a changed score replaces the old one: one row per rater x clip
    assert _post(url + "/api/rate", {"clip": first, "scene": 5, "motion": 2}, token=alice)[1]["done"] == 1
    assert _post(url + "/api/rate", {"rater": "alice", "clip": second, "scene": 1, "motion": 1},
                 token=alice)[1]["done"] == 2
    rows = sqlite3.connect(path / "ratings.sqlite").execute("SELECT rater, clip, scene, motion FROM ratings "
                                                            "ORDER BY scene").fetchall()
    assert rows == [("alice", second, 1, 1), ("alice", first, 5, 2)]
    # resume: the same order and the scores given, for the same name (spaces and case folded) and token
    assert _post(url + "/api/login", {"rater": " Alice "}, token=alice)[1] == {"rater": "alice", "token": alice,
                                                                                "new": False}
    again = json.loads(_get(url + "/api/session", alice)[1])
    assert [c["id"] for c in again["order"]] == order and again["done"] == 2
    assert again["ratings"] == {first: {"scene": 5, "motion": 2}, second: {"scene": 1, "motion": 1}}
    other = json.loads(_get(url + "/api/session", _post(url + "/api/login", {"rater": "bob"})[1]["token"])[1])
    assert other["done"] == 0 and [c["id"] for c in other["order"]] != order  # each rater has an own order
    # bad input: a clear one-line message, nothing stored
    bad = [({"rater": "alice", "clip": first, "scene": 7, "motion": 2}, 400, "scene must be a whole number from 1 to 5, got 7"),
           ({"rater": "alice", "clip": first, "scene": 2, "motion": 0}, 400, "motion must be a whole number from 1 to 5, got 0"),
           ({"rater": "alice", "clip": first, "scene": 2.5, "motion": 2}, 400, "scene must be a whole number"),
           ({"rater": "alice", "clip": first, "scene": True, "motion": 2}, 400, "scene must be a whole number"),
           ({"rater": "alice", "clip": first, "scene": 2}, 400, "motion is required"),
           ({"rater": "alice", "clip": "0123456789abcdef", "scene": 2, "motion": 2}, 404, "unknown clip '0123456789abcdef'"),
           ({"rater": "  ", "clip": first, "scene": 2, "motion": 2}, 400, "rater is required: enter your name"),
           ({"rater": "bob", "clip": first, "scene": 2, "motion": 2}, 403, "this token is 'alice''s"),
           ({"rater": "alice", "scene": 2, "motion": 2}, 400, "clip is required"),
           ({"rater": "alice", "clip": first, "scene": 2, "motion": 2, "method": "x"}, 400, "unknown field(s) method"),
           ([1, 2], 400, "the request body must be a JSON object")]
    for body, code, msg in bad:
        status, err = _post(url + "/api/rate", body, token=alice)
        assert status == code and err["error"].startswith(msg) and "\n" not in err["error"], (body, err)
    assert _post(url + "/api/rate", None, raw=b"{not json", token=alice)[1] == {"error": "the request body is not JSON"}
    assert _post(url + "/api/rate", {"clip": first, "scene": 2, "motion": 2})[0] == 401  # no token
    assert _get(url + "/api/session")[0] == 401 and _get(url + "/api/session?rater=alice")[0] == 401
    assert sqlite3.connect(path / "ratings.sqlite").execute("SELECT COUNT(*) FROM ratings").fetchone()[0] == 2
    # the key and anything not a study token stay unreachable
    for p in ("/key.json", "/clips/../key.json", "/clips/%2e%2e/key.json", "/ratings.sqlite",
              "/static/../build.py", "/clips/0123456789abcdef.gif", "/scenes/x.png"):
        assert _get(url + p)[0] == 404, p
    status, body, ctype = _get(url + f"/clips/{first}.gif")
    assert status == 200 and ctype == "image/gif" and body[:6] == b"GIF89a"


def test_two_raters_at_once(server):
    path, url = server
    order = [c["id"] for c in json.loads((path / "study.json").read_text())["clips"]]
    errors = []

    tokens = {r: _post(url + "/api/login", {"rater": r})[1]["token"] for r in ("r1", "r2")}

    def rate(rater):
        for k, clip in enumerate(order):
            status, body = _post(url + "/api/rate", {"clip": clip, "scene": 1 + k % 5, "motion": 2}, token=tokens[rater])
            if status != 200:
                errors.append(body)

    threads = [threading.Thread(target=rate, args=(r,)) for r in ("r1", "r2")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    conn = sqlite3.connect(path / "ratings.sqlite")
    assert conn.execute("SELECT rater, COUNT(*) FROM ratings GROUP BY rater").fetchall() == [("r1", 3 * N), ("r2", 3 * N)]
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


# ---- the report ----------------------------------------------------------------------------
def test_report_table5_counts_and_agreement(study, tmp_path):
    from sgm.study.db import connect, upsert

    path = fresh_copy(study, tmp_path)
    key = json.loads((path / "key.json").read_text())
    rng = np.random.default_rng(0)
    expected = {m: {"scene": [], "motion": []} for m in key["methods"]}
    conn = connect(path / "ratings.sqlite")
    for rater in ("ann", "ben", "cy"):
        for clip, v in key["clips"].items():
            if rater == "cy" and v["condition"] == 0:
                continue  # cy stopped early: two raters only on those clips
            base = 5 if v["method"] == "GT" else 2
            sc, mo = int(np.clip(base + rng.integers(-1, 2), 1, 5)), int(rng.integers(1, 6))
            upsert(conn, rater, clip, sc, mo)
            expected[v["method"]]["scene"].append(sc)
            expected[v["method"]]["motion"].append(mo)
    conn.close()
    rep = study_report(path)
    assert rep["raters"] == 3 and rep["ratings"] == 3 * (3 * N) - 3
    assert rep["per_rater"] == {"ann": 3 * N, "ben": 3 * N, "cy": 3 * N - 3} and rep["complete_raters"] == 2
    table = {r["method"]: r for r in rep["table"]}
    assert list(table) == [*NAMES, "GT"]
    for m, scores in expected.items():
        for s, vals in scores.items():
            assert table[m][s]["mean"] == pytest.approx(np.mean(vals))
            assert table[m][s]["std"] == pytest.approx(np.std(vals, ddof=1))
            assert table[m][s]["n"] == len(vals)
        assert table[m]["raters"] == 3
    assert table["GT"]["scene"]["mean"] > table[NAMES[0]]["scene"]["mean"]
    # scene scores follow the method (GT high, models low): raters agree; motion scores are random
    a = rep["agreement"]
    assert a["scene"]["ordinal"] > 0.5 and abs(a["motion"]["interval"]) < 0.4
    assert a["scene"]["pairable_clips"] == 3 * N
    md = (path / "report.md").read_text()
    gt = table["GT"]
    assert f"| GT | {gt['scene']['mean']:.2f} ({gt['scene']['std']:.2f}) | " in md and "| Method | Scene ↑ | Human ↑ |" in md
    saved = json.loads((path / "report.json").read_text())
    assert saved["table"] == json.loads(json.dumps(rep["table"])) and saved["agreement"]["scene"]["ordinal"] == a["scene"]["ordinal"]


# ---- a rater in a real browser -------------------------------------------------------------
@pytest.mark.browser
def test_rate_three_clips_in_the_browser_and_find_them_in_the_report(server):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    path, url = server
    with chrome() as d:
        wait = WebDriverWait(d, 10)
        d.get(url + "/")
        wait.until(EC.visibility_of_element_located((By.ID, "rater"))).send_keys("Dana")
        d.find_element(By.ID, "start").click()
        wait.until(EC.visibility_of_element_located((By.ID, "clip")))
        scores = [(4, 2), (1, 5), (3, 3)]
        seen = []
        for k, (sc, mo) in enumerate(scores):
            wait.until(EC.text_to_be_present_in_element((By.ID, "progress"), f"Clip {k + 1} of {3 * N}"))
            seen.append(d.find_element(By.ID, "clip").get_attribute("src").rsplit("/", 1)[1][:-4])
            assert not d.find_element(By.ID, "next").is_enabled()  # both scores first
            d.find_element(By.CSS_SELECTOR, f"label:has(#scene-{sc})").click()
            d.find_element(By.CSS_SELECTOR, f"label:has(#motion-{mo})").click()
            wait.until(lambda _: images_loaded(d) and all(ok for _, ok in images_loaded(d)))
            d.find_element(By.ID, "next").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "progress"), f"Clip 4 of {3 * N}"))
        # back to the third clip: its scores are shown; change one
        d.find_element(By.ID, "back").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "progress"), "Clip 3 of"))
        assert d.find_element(By.ID, "scene-3").is_selected() and d.find_element(By.ID, "motion-3").is_selected()
        d.find_element(By.CSS_SELECTOR, "label:has(#motion-5)").click()
        d.find_element(By.ID, "next").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "progress"), "Clip 4 of"))
        # stop, and come back later (a new page load): resumes at the first unrated clip
        d.find_element(By.ID, "stop").click()
        d.get(url + "/")
        wait.until(EC.visibility_of_element_located((By.ID, "start")))
        assert d.find_element(By.ID, "rater").get_attribute("value") == "Dana"
        d.find_element(By.ID, "start").click()
        wait.until(EC.text_to_be_present_in_element((By.ID, "progress"), f"Clip 4 of {3 * N} (3 rated)"))
        assert console_errors(d) == []
        page = d.page_source
    assert not any(name in page for name in NAMES)
    rep = study_report(path)
    key = json.loads((path / "key.json").read_text())
    assert rep["per_rater"] == {"dana": 3}  # names are folded: "Dana" and "dana" are one rater
    rows = sqlite3.connect(path / "ratings.sqlite").execute("SELECT clip, scene, motion FROM ratings "
                                                            "WHERE rater = 'dana'").fetchall()
    assert sorted(rows) == sorted([(seen[0], 4, 2), (seen[1], 1, 5), (seen[2], 3, 5)])
    per_method = Counter(key["clips"][c]["method"] for c in seen)
    assert {r["method"]: r["ratings"] for r in rep["table"]} == {m: per_method.get(m, 0) for m in key["methods"]}
