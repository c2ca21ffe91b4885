// The rating page of sgm-study: one clip at a time, two 1-5 scores, back, stop and resume.
// A rater's token (from /api/login at the first visit, or an invitation link /#t=TOKEN) is kept
// in this browser's localStorage per name and sent as X-Rater-Token: only its owner reads or
// changes that rater's scores.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const TOKENS = "sgm-study-tokens";
  let info = null;      // /api/study
  let session = null;   // /api/session: order and the scores given so far
  let token = null;     // the current rater's token
  let pos = 0;          // index into session.order

  // the same folding as the server's (NFKC, case, runs of spaces), close enough to find a token
  const nameKey = (name) => name.normalize("NFKC").toLowerCase().split(/\s+/).filter(Boolean).join(" ");

  function tokens() {
    try {
      const t = JSON.parse(localStorage.getItem(TOKENS) || "{}");
      return t && typeof t === "object" ? t : {};
    } catch (err) {
      return {};
    }
  }

  function keepToken(names, tok) {
    const t = tokens();
    for (const name of names) t[nameKey(name)] = tok;
    localStorage.setItem(TOKENS, JSON.stringify(t));
    localStorage.setItem("sgm-study-rater", names[0]);
  }

  function showError(msg) {
    const e = $("error");
    e.textContent = msg || "";
    e.hidden = !msg;
  }

  async function api(path, body, tok) {
    const headers = {};
    if (tok) headers["X-Rater-Token"] = tok;
    const opts = {headers: headers};
    if (body !== undefined) {
      opts.method = "POST";
      headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
    let r;
    try {
      r = await fetch(path, opts);
    } catch (err) {
      throw new Error("the study server cannot be reached (is sgm-study serve still running?)");
    }
    const data = await r.json().catch(() => ({}));
    if (!r.ok) throw new Error(data.error || ("request failed: HTTP " + r.status));
    return data;
  }

  function show(section) {
    for (const id of ["login", "rating", "finished"]) $(id).hidden = id !== section;
  }

  function buildScoreForm() {
    const form = $("scores");
    form.textContent = "";
    for (const s of info.scores) {
      const fs = document.createElement("fieldset");
      const lg = document.createElement("legend");
      lg.textContent = s.question;
      fs.appendChild(lg);
      const row = document.createElement("div");
      row.className = "scale";
      info.scale_labels.forEach((label, i) => {
        const l = document.createElement("label");
        const input = document.createElement("input");
        input.type = "radio";
        input.name = s.key;
        input.value = String(i + 1);
        input.id = s.key + "-" + (i + 1);
        input.addEventListener("change", updateNext);
        const span = document.createElement("span");
        span.textContent = label;
        l.appendChild(input);
        l.appendChild(span);
        row.appendChild(l);
      });
      fs.appendChild(row);
      form.appendChild(fs);
    }
  }

  function chosen(key) {
    const c = document.querySelector('input[name="' + key + '"]:checked');
    return c ? Number(c.value) : null;
  }

  function updateNext() {
    $("next").disabled = !info.scores.every((s) => chosen(s.key) !== null);
  }

  function render() {
    const total = session.order.length;
    if (pos >= total) {
      show("finished");
      $("done-text").textContent = "All " + total + " clips are rated. Thank you, " + session.rater +
        "! You can close this page, or review and change your scores.";
      return;
    }
    show("rating");
    $("instructions").textContent = info.instructions;
    const clip = session.order[pos];
    $("clip").src = "/clips/" + clip.id + ".gif";
    $("scene-img").src = "/scenes/" + clip.scene + ".png";
    $("progress").textContent = "Clip " + (pos + 1) + " of " + total + " (" + Object.keys(session.ratings).length +
      " rated)";
    const given = session.ratings[clip.id] || {};
    for (const s of info.scores) {
      for (const input of document.querySelectorAll('input[name="' + s.key + '"]')) {
        input.checked = given[s.key] === Number(input.value);
      }
    }
    $("back").disabled = pos === 0;
    updateNext();
  }

  function firstUnrated() {
    const i = session.order.findIndex((c) => !(c.id in session.ratings));
    return i < 0 ? session.order.length : i;
  }

  async function start(ev) {
    ev.preventDefault();
    showError("");
    const name = $("rater").value.trim();
    try {
      const login = await api("/api/login", {rater: name}, tokens()[nameKey(name)]);
      await begin(login.token, name);
    } catch (err) {
      showError(err.message);
    }
  }

  async function begin(tok, typed) {
    session = await api("/api/session", undefined, tok);
    token = tok;
    keepToken(typed ? [typed, session.rater] : [session.rater], tok);
    pos = firstUnrated();
    render();
  }

  function resumeLink() {
    return location.origin + "/#t=" + token;
  }

  async function next() {
    showError("");
    const clip = session.order[pos];
    const body = {clip: clip.id};
    for (const s of info.scores) body[s.key] = chosen(s.key);
    try {
      await api("/api/rate", body, token);
    } catch (err) {
      showError(err.message);
      return;
    }
    const saved = {};
    for (const s of info.scores) saved[s.key] = body[s.key];
    session.ratings[clip.id] = saved;
    pos += 1;
    render();
  }

  function back() {
    showError("");
    if (pos > 0) pos -= 1;
    render();
  }

  function stop() {
    showError("");
    show("login");
    $("rater").value = session ? session.rater : "";
    $("instructions").textContent = "Your scores so far are saved. Enter the same name to go on where you stopped.";
    $("resume").textContent = "To go on in another browser, open your own link (keep it to yourself): " +
      resumeLink();
    $("resume").hidden = false;
  }

  async function init() {
    try {
      info = await api("/api/study");
    } catch (err) {
      showError(err.message);
      return;
    }
    document.title = info.title;
    $("title").textContent = info.title;
    $("instructions").textContent = info.instructions;
    buildScoreForm();
    $("rater").value = localStorage.getItem("sgm-study-rater") || "";
    $("login").addEventListener("submit", start);
    $("next").addEventListener("click", next);
    $("back").addEventListener("click", back);
    $("stop").addEventListener("click", stop);
    $("review").addEventListener("click", () => { pos = 0; render(); });
    show("login");
    const m = /^#t=([A-Za-z0-9_-]{16,64})$/.exec(location.hash);
    if (m) {  // an invitation (or resume) link: the token is the rater's key; drop it from the address bar
      history.replaceState(null, "", location.pathname);
      try {
        await begin(m[1]);
      } catch (err) {
        showError(err.message);
      }
    }
  }

  init();
})();
