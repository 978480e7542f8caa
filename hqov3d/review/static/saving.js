/* hqov3d review page: keeping and saving decisions (window.HQVS; review.js holds the page's state).
   Decisions and changes are fid -> proposal key -> decision; in changes, null is a cleared decision. Track
   decisions ride in the same map as one more group, TRACKS (track id -> decision): a name no frame id has, so that
   every function here treats them alike; the file keeps them apart (file() / load()).
   Served (--serve), the saved decisions come with their revision (the ETag of GET api/decisions) and a save is
   sent with it (If-Match): the server refuses (409) a save over a file another tab saved meanwhile. */
"use strict";
window.HQVS = (function () {
  var TRACKS = "\u0001tracks";
  function stored(key) {
    try { return JSON.parse(localStorage.getItem(key) || "{}") || {}; } catch (e) { return {}; }
  }
  function same(a, b) { return JSON.stringify(a) === JSON.stringify(b); }

  /* decisions for frames or proposals the page does not have (the run changed since) dropped, in place, so
     that a save never carries keys the server and export would refuse */
  function prune(dec, frames) {
    var keys = {}; keys[TRACKS] = {};
    frames.forEach(function (f) {
      keys[f.id] = {};
      f.p.forEach(function (r) { keys[f.id][r[4]] = true; if (r[5] != null) keys[TRACKS][r[5]] = true; });
    });
    Object.keys(dec).forEach(function (fid) {
      if (!keys[fid]) { delete dec[fid]; return; }
      Object.keys(dec[fid]).forEach(function (k) { if (!keys[fid][k]) delete dec[fid][k]; });
      if (!Object.keys(dec[fid]).length) delete dec[fid];
    });
    return dec;
  }
  /* base with the changes applied; neither is changed */
  function overlay(base, changes) {
    var out = JSON.parse(JSON.stringify(base || {}));
    Object.keys(changes).forEach(function (fid) {
      Object.keys(changes[fid]).forEach(function (k) {
        var d = changes[fid][k];
        if (d) (out[fid] = out[fid] || {})[k] = d; else if (out[fid]) delete out[fid][k];
      });
      if (out[fid] && !Object.keys(out[fid]).length) delete out[fid];
    });
    return out;
  }
  function count(changes) {
    return Object.keys(changes).reduce(function (n, fid) { return n + Object.keys(changes[fid]).length; }, 0);
  }
  /* the changes that were saved (the same decision in saved) dropped from changes, in place */
  function forget(changes, saved) {
    Object.keys(saved).forEach(function (f) {
      Object.keys(saved[f]).forEach(function (k) { if (changes[f] && same(changes[f][k], saved[f][k])) delete changes[f][k]; });
      if (changes[f] && !Object.keys(changes[f]).length) delete changes[f];
    });
    return changes;
  }
  /* localStorage key: one change added (fid, k, d) or, with saved, the saved ones dropped; shared by the tabs */
  function keep(key, fid, k, d, saved) {
    try {
      var u = stored(key);
      if (saved) forget(u, saved); else (u[fid] = u[fid] || {})[k] = d;
      if (Object.keys(u).length) localStorage.setItem(key, JSON.stringify(u)); else localStorage.removeItem(key);
    } catch (e) { /* private mode: memory only */ }
  }
  function answer(x) {
    try { return JSON.parse(x.responseText) || {}; } catch (e) { return {error: x.responseText || ""}; }
  }
  /* the decisions file of map dec (TRACKS apart) */
  function file(schema, version, fingerprint, run, dec) {
    var frames = {};
    Object.keys(dec).forEach(function (g) { if (g !== TRACKS) frames[g] = dec[g]; });
    return {schema: schema, version: version, run: {fingerprint: fingerprint, path: run}, decisions: frames,
            tracks: dec[TRACKS] || {}};
  }
  /* GET the saved decisions: done(ok, decisions (with TRACKS), revision) */
  function load(done) {
    var x = new XMLHttpRequest();
    x.open("GET", "api/decisions");
    x.onload = function () {
      var r = answer(x), dec = r.decisions || {};
      if (r.tracks && Object.keys(r.tracks).length) dec[TRACKS] = r.tracks;
      done(x.status === 200 && !r.error, dec, x.getResponseHeader("ETag"));
    };
    x.onerror = function () { done(false, {}, null); };
    x.send();
  }
  /* POST a decisions file over revision rev: done(status, answer, new revision); status 0: unreachable */
  function post(file, rev, done) {
    var x = new XMLHttpRequest();
    x.open("POST", "api/decisions"); x.setRequestHeader("Content-Type", "application/json");
    if (rev) x.setRequestHeader("If-Match", rev);
    x.onload = function () { var r = answer(x); done(x.status, r, x.getResponseHeader("ETag") || (r.revision && '"' + r.revision + '"')); };
    x.onerror = function () { done(0, {}, null); };
    x.send(JSON.stringify(file));
  }
  /* saving of page state S ({dec, mine, rev, dirty}): ctx {served, unsaved (localStorage key), file() (the
     decisions file of S), el (the save state line), frames (the index's), refresh() (after a reload)}
     -> {save, download, status} */
  function saver(S, ctx) {
    function download() {
      var blob = new Blob([JSON.stringify(ctx.file(), null, 1)], {type: "application/json"});
      var a = document.createElement("a");
      a.href = URL.createObjectURL(blob); a.download = "decisions.json";
      document.body.appendChild(a); a.click(); a.remove();
      S.dirty = false; status("downloaded decisions.json");
    }
    /* the save state line; bad: in red; offer: with a button that reloads the saved decisions */
    function status(text, bad, offer) {
      var el = ctx.el;
      el.textContent = text; el.className = bad ? "bad" : "";
      if (!offer) return;
      var b = document.createElement("button");
      b.id = "b-reload"; b.textContent = "reload saved decisions"; b.onclick = reloadSaved;
      b.title = "load what was saved meanwhile, with your unsaved changes on top";
      el.appendChild(document.createTextNode(" ")); el.appendChild(b);
    }
    function save() {
      if (!ctx.served) return download();
      var sent = JSON.parse(JSON.stringify(S.mine));
      post(ctx.file(), S.rev, function (code, r, rev) {
        if (code !== 200) {
          return status("NOT saved: " + (code ? r.error || "HTTP " + code : "the server is unreachable") +
                        (code === 409 || code === 428 ? "" : " (your changes stay in this browser; or download)"),
                        true, code === 409 || code === 428);
        }
        S.rev = rev;
        keep(ctx.unsaved, null, null, null, sent);
        S.dirty = count(forget(S.mine, sent)) > 0;  // changes made while it was on its way stay unsaved
        status((S.dirty ? "saved (later changes not yet) to " : "saved to ") + r.path +
               (r.kept ? "; the earlier file did not fit this run and is kept as " + r.kept : ""));
      });
    }
    /* the decisions saved meanwhile (by another tab), with this page's unsaved changes on top */
    function reloadSaved() {
      load(function (ok, base, rev) {
        if (!ok) return status("NOT reloaded: the server is unreachable (your changes stay in this browser)", true);
        S.rev = rev; S.dec = prune(overlay(base, S.mine), ctx.frames);
        var n = count(S.mine);
        S.dirty = n > 0;
        status(n ? "reloaded the saved decisions with your " + n + " unsaved changes on top: save again"
                 : "reloaded the saved decisions");
        ctx.refresh();
      });
    }
    return {save: save, download: download, status: status};
  }
  return {TRACKS: TRACKS, file: file, saver: saver, stored: stored, prune: prune, overlay: overlay, count: count, forget: forget, keep: keep, load: load, post: post};
})();
