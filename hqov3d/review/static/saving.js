/* hqov3d review page: keeping and saving decisions (window.HQVS; review.js holds the page's state).
   Decisions and changes are fid -> proposal key -> decision; in changes, null is a cleared decision.
   Served (--serve), the saved decisions come with their revision (the ETag of GET api/decisions) and a save is
   sent with it (If-Match): the server refuses (409) a save over a file another tab saved meanwhile. */
"use strict";
window.HQVS = (function () {
  function stored(key) {
    try { return JSON.parse(localStorage.getItem(key) || "{}") || {}; } catch (e) { return {}; }
  }
  function same(a, b) { return JSON.stringify(a) === JSON.stringify(b); }

  /* decisions for frames or proposals the page does not have (the run changed since) dropped, in place, so
     that a save never carries keys the server and export would refuse */
  function prune(dec, frames) {
    var keys = {};
    frames.forEach(function (f) { keys[f.id] = {}; f.p.forEach(function (r) { keys[f.id][r[4]] = true; }); });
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
  /* GET the saved decisions: done(ok, decisions, revision) */
  function load(done) {
    var x = new XMLHttpRequest();
    x.open("GET", "api/decisions");
    x.onload = function () { var r = answer(x); done(x.status === 200 && !r.error, r.decisions || {}, x.getResponseHeader("ETag")); };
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
  return {stored: stored, prune: prune, overlay: overlay, count: count, forget: forget, keep: keep, load: load, post: post};
})();
