/* hqov3d review page: frame list, filters, per-frame loading, selection, decisions per box and per track, saving.
   The index (window.HQOV3D_REVIEW_INDEX) lists frames; a frame's data file calls HQOV3D_REVIEW.frame(payload)
   when the page injects it (pages opened from disk cannot fetch JSON). Decisions: decide.js (HQVD); saving:
   saving.js (HQVS); tracks: tracks.js (HQVT); box editing: editing.js (HQVE), boxviews.js (HQVB); panels.js. */
"use strict";
(function () {
  var IX = window.HQOV3D_REVIEW_INDEX, $ = function (id) { return document.getElementById(id); };
  var served = /^https?:$/.test(location.protocol), TR = HQVS.TRACKS, TRACKS_OF = HQVT.index(IX.frames);
  var LSKEY = "hqov3d-review:" + (IX.fingerprint || "") + ":" + IX.run;  // two runs of one config stay apart
  var UNSAVED = LSKEY + ":unsaved";  // served: this browser's changes not saved yet (all its tabs')
  // dec: the decisions shown (TRACKS: the tracks'); mine: this page's changes since it loaded or saved; rev: the
  // revision of the server's file they are based on; mode: what a key decides ("track" or "box"); draft: the
  // selected box while it is dragged; want: the proposal to select in the frame being shown
  var S = {list: [], pos: -1, frame: null, pts: null, sel: -1, hov: -1, view: null, cache: {}, order: [],
           pending: {}, dec: {}, mine: {}, rev: null, dirty: false, mode: IX.tracked ? "track" : "box",
           draft: null, want: null, follow: null, trs: [null, null], at: {}};
  var timing = window.__review = {openMs: null, firstFrameMs: null, steps: [], ready: false, sidePoints: 0};

  if (!served) S.dec = HQVS.prune(HQVS.stored(LSKEY), IX.frames);  // from disk: the whole work is in localStorage

  window.HQOV3D_REVIEW = {frame: function (p) {
    S.cache[p.id] = p; S.order.push(p.id);
    while (S.order.length > 12) { var old = S.order.shift(); if (!S.frame || old !== S.frame.id) delete S.cache[old]; }
    var cb = S.pending[p.id]; delete S.pending[p.id];
    if (cb) cb.forEach(function (f) { f(p); });
  }};
  function load(entry, done) {
    if (S.cache[entry.id]) return done(S.cache[entry.id]);
    if (S.pending[entry.id]) return S.pending[entry.id].push(done);
    S.pending[entry.id] = [done];
    var sc = document.createElement("script");
    sc.src = entry.f;
    sc.onload = function () { sc.remove(); };
    sc.onerror = function () { sc.remove(); delete S.pending[entry.id]; done(null); };
    document.head.appendChild(sc);
  }

  /* -- decisions -- */
  function eff(q) { return HQVD.effective(S.dec, S.frame.id, q); }
  function trackDec(q) { return q.track != null ? (S.dec[TR] || {})[q.track] : undefined; }
  /* proposal q's own decision, else its track's taken as its own (where a per-box change starts from) */
  function ownDec(q) { return (S.dec[S.frame.id] || {})[q.key] || HQVD.fromTrack(trackDec(q), q); }
  function setDec(group, key, d) {
    S.draft = null;
    if (!S.dec[group]) S.dec[group] = {};
    if (d) S.dec[group][key] = d; else delete S.dec[group][key];
    if (!Object.keys(S.dec[group]).length) delete S.dec[group];
    (S.mine[group] = S.mine[group] || {})[key] = d || null;
    S.dirty = true;
    if (served) HQVS.keep(UNSAVED, group, key, d || null);
    else try { localStorage.setItem(LSKEY, JSON.stringify(S.dec)); } catch (e) { /* private mode: memory only */ }
    status("unsaved changes");
    if (group === TR) (TRACKS_OF[key] || []).forEach(function (m) { refreshRow(S.at[m[0]]); });  // its frames' rows
    else refreshRow(S.pos);
    render();
  }
  function decisionsFile() { return HQVS.file(IX.schema, IX.version, IX.fingerprint, IX.run, S.dec); }
  var SAVE = HQVS.saver(S, {served: served, unsaved: UNSAVED, file: decisionsFile, el: $("savestate"), frames: IX.frames,
                            refresh: function () { applyFilters(); }});
  var status = SAVE.status, save = SAVE.save, download = SAVE.download;
  /* accept / reject (extra: {name} or {turn}) the selected box, or its whole track in track mode */
  function act(action, extra) {
    var q = current(); if (!q) return;
    if (S.mode === "track" && q.track != null) return setDec(TR, q.track, HQVD.decide(trackDec(q), action, extra, q.name));
    setDec(S.frame.id, q.key, HQVD.decide(ownDec(q), action, extra, q.name));
  }
  function clear() {
    var q = current(); if (!q) return;
    if (S.mode === "track" && q.track != null) setDec(TR, q.track, null); else setDec(S.frame.id, q.key, null);
  }
  /* the selected box edited to b: its own decision (a box is one frame's) */
  function setBox(b) {
    var q = current(); if (!q || !b) return;
    setDec(S.frame.id, q.key, HQVD.withBox(ownDec(q), b, IX.max_extent, IX.max_range));
  }
  function sizeToTrack() {
    var q = current(), b = selectedBox();
    if (!q || q.track == null) return status("this box is in no track", true);
    setDec(TR, q.track, HQVD.withSize(trackDec(q), [b[3], b[4], b[5]], IX.max_extent));
    status("size " + b.slice(3, 6).map(function (v) { return v.toFixed(2); }).join(" x ") + " for every box of track " + q.track);
  }
  function fitSelected() {
    var b = selectedBox(); if (!b) return;
    var f = HQVB.fit(S.pts, b);
    if (!f) return status("fewer than 2 returns inside the box: nothing to fit", true);
    setBox(f);
  }
  function rotateSelected(deg) {
    var b = selectedBox(); if (!b) return;
    b = b.slice(); b[6] += deg * Math.PI / 180; setBox(b);
  }

  /* -- frame list and filters -- */
  function reviewed(e) {
    return e.p.filter(function (r) { return HQVD.effective(S.dec, e.id, {key: r[4], track: r[5]}).d; }).length;
  }
  function applyFilters() {
    var f = HQVP.filters(), propFilter = f.cls !== "" || f.smin > 0 || f.smax < 1 || f.pts > 0 || f.iou > 0, cur = S.list[S.pos];
    S.list = [];
    IX.frames.forEach(function (e, i) {
      if (f.gt && !e.gt) return;
      if (propFilter && !e.p.some(function (r) { return HQVP.matches(r, f); })) return;
      if (f.todo && reviewed(e) === e.p.length) return;
      S.list.push(i);
    });
    relist();
    var k = S.list.indexOf(cur);
    S.pos = -1;
    if (S.list.length) show(k >= 0 ? k : 0);
  }
  function relist() {
    S.at = {};  // frame index -> its position in the list
    S.list.forEach(function (i, k) { S.at[i] = k; });
    $("frames").innerHTML = S.list.map(function (i, k) { return rowHtml(i, k); }).join("");
    $("listinfo").textContent = S.list.length + " of " + IX.frames.length + " frames";
  }
  function rowHtml(i, k) {
    var e = IX.frames[i], r = reviewed(e), cls = "frow" + (k === S.pos ? " cur" : "") + (e.ok ? "" : " bad") +
        (e.p.length && r === e.p.length ? " done" : "");
    return '<div class="' + cls + '" data-k="' + k + '" title="' + HQVP.esc(e.id) + '"><span class="c">' + r + "/" +
      e.p.length + (e.gt ? " · gt " + e.gt : "") + "</span>" + HQVP.esc(e.id) + "</div>";
  }
  function refreshRow(k) {
    if (k === undefined) return;
    var el = $("frames").querySelector('[data-k="' + k + '"]');
    if (el) el.outerHTML = rowHtml(S.list[k], k);
  }

  /* -- showing a frame -- */
  function show(k) {
    if (k < 0 || k >= S.list.length) return;
    var q = current(); if (q && q.track != null) S.follow = q.track;  // the next frame selects the same track
    var prev = S.pos; S.pos = k; refreshRow(prev); refreshRow(k);
    var el = $("frames").querySelector('[data-k="' + k + '"]');
    if (el) el.scrollIntoView({block: "nearest"});
    var e = IX.frames[S.list[k]], t0 = performance.now();
    $("frameinfo").textContent = (k + 1) + " / " + S.list.length + "  " + e.id;
    if (!e.ok) { S.frame = null; clearViews("this frame failed in the run: " + (e.error || "")); return; }
    load(e, function (p) {
      if (S.list[S.pos] !== S.list[k]) return;  // the user moved on
      if (!p) { S.frame = null; clearViews("no page data for this frame (" + e.f + ")"); return; }
      var follow = S.follow != null ? HQVT.inFrame(e, S.follow) : -1;
      S.frame = p; S.pts = HQV.decodePoints(p.points); S.hov = -1; S.draft = null;
      S.sel = S.want != null && S.want < p.proposals.length ? S.want : follow >= 0 ? follow : p.proposals.length ? 0 : -1;
      S.want = null;
      if (!S.view) fitView();
      HQVP.buildCams(p, t0, timing);
      render();
      timing.steps.push({frame: p.id, dataMs: performance.now() - t0, imagesMs: null});
      if (timing.firstFrameMs === null) timing.firstFrameMs = performance.now();
      var nx = S.list[k + 1];
      if (nx !== undefined && IX.frames[nx].ok) load(IX.frames[nx], function () {});  // prefetch
    });
  }
  function goTo(fi, pi) {
    var k = S.list.indexOf(fi);
    if (k < 0) return status("that frame is hidden by the filters", true);
    if (k === S.pos) return select(pi);
    S.want = pi; show(k);
  }
  function clearViews(msg) {
    $("cams").innerHTML = '<div style="padding:8px">' + HQVP.esc(msg) + "</div>";
    ["proplist", "prov", "track", "boxfields"].forEach(function (id) { $(id).innerHTML = ""; });
    S.pts = new Int16Array(0); render();
  }
  function items() {
    var p = S.frame; if (!p) return [];
    return p.proposals.map(function (q, i) {
      var e = eff(q), d = e.d || {};
      return {box: S.draft && i === S.sel ? S.draft : HQVD.boxOf(q.box, e.d), name: d.name || q.name, action: d.action, d: e.d,
              by: e.by, hot: i === S.sel || i === S.hov, before: i === S.sel && q.prov.box_before ? q.prov.box_before : null};
    });
  }
  function selectedBox() { var it = items()[S.sel]; return it ? it.box : null; }
  function render() {
    var it = items(), gt = S.frame ? S.frame.gt : [], sel = it[S.sel];
    HQV.drawBev($("bev"), S.frame, S.pts || new Int16Array(0), S.view || {cx: 0, cy: 0, s: 5}, it, gt, IX.colors);
    if (sel) HQVE.drawHandles(sel.box);
    S.camHits = [];
    document.querySelectorAll("#cams canvas").forEach(function (cv) {
      S.camHits[+cv.dataset.ci] = HQV.drawCam(cv, S.frame.cameras[+cv.dataset.ci], it, gt, IX.colors);
    });
    $("boxviews").hidden = !sel;
    if (sel) {
      var loc = HQVB.local(S.pts, sel.box, HQVB.margin(sel.box)), fixed = HQVE.viewDrag(), col = IX.colors[sel.name] || "#f0f";
      var side = HQVB.draw($("sv-side"), loc, sel.box, 0, col, "side", fixed && fixed.axis === 0 ? fixed : null);
      var front = HQVB.draw($("sv-front"), loc, sel.box, 1, col, "front", fixed && fixed.axis === 1 ? fixed : null);
      S.trs = [side.tr, front.tr]; timing.sidePoints = side.drawn;
    }
    $("b-mode").textContent = "decide: " + (S.mode === "track" ? "whole track" : "one box");
    if (!S.frame) return;
    HQVP.list($("proplist"), S.frame, it, S.sel, S.hov, IX.classes, IX.colors);
    HQVP.prov($("prov"), S.frame, it, S.hov >= 0 ? S.hov : S.sel);
    HQVE.fields($("boxfields"), sel ? sel.box : null);
    var q = current(), members = q && q.track != null ? TRACKS_OF[q.track] : null;
    $("track").innerHTML = members ? HQVT.strip(q.track, members, IX.frames, S.dec, [S.list[S.pos], S.sel], S.mode) : "";
  }
  function current() { return S.frame && S.sel >= 0 ? S.frame.proposals[S.sel] : null; }
  function select(i) { S.sel = i; S.draft = null; render(); }
  function setHov(i) { if (i !== S.hov) { S.hov = i; render(); } }
  function fitView() {
    var cv = $("bev"), r = 50;
    S.view = {cx: 0, cy: 0, s: Math.min(cv.clientWidth, cv.clientHeight) / (2 * r) || 5};
  }

  /* -- pointer input -- */
  var bev = $("bev");
  HQVE.init({bev: bev, view: function () { return S.view; }, items: items, selected: selectedBox,
             hov: function () { return S.hov; }, setHov: setHov, select: select,
             draft: function (b) { S.draft = b; render(); }, draftBox: function () { return S.draft; },
             commit: setBox, render: render, status: status}, $("sv-side"), $("sv-front"), $("boxfields"),
            function () { return S.trs; });
  timing.screenOf = function (x, y) {  // for tests: page coordinates of LiDAR point (x, y) in the BEV
    var r = bev.getBoundingClientRect(), s = HQVE.screen(x, y);
    return [r.left + s[0], r.top + s[1]];
  };
  timing.decisions = function () { return decisionsFile(); };
  timing.state = function () {  // for tests and bench/review_keys.py: what the page shows now
    return {frame: S.frame && S.frame.id, pos: S.pos, sel: S.sel, mode: S.mode,
            shown: items().map(function (it) { return it.action || null; }),
            tracks: S.frame ? S.frame.proposals.map(function (q) { return q.track; }) : []};
  };
  bev.addEventListener("wheel", function (ev) {
    ev.preventDefault();
    var w = HQV.screenToBev(S.view, bev.clientWidth, bev.clientHeight, ev.offsetX, ev.offsetY), f = Math.exp(-ev.deltaY * 0.0015);
    S.view.s = Math.max(0.5, Math.min(400, S.view.s * f));
    var w2 = HQV.screenToBev(S.view, bev.clientWidth, bev.clientHeight, ev.offsetX, ev.offsetY);
    S.view.cx += w[0] - w2[0]; S.view.cy += w[1] - w2[1]; render();
  }, {passive: false});
  window.addEventListener("resize", function () { render(); });
  $("frames").addEventListener("click", function (ev) { var r = ev.target.closest(".frow"); if (r) show(+r.dataset.k); });
  $("track").addEventListener("click", function (ev) {
    var r = ev.target.closest(".trow"); if (r) goTo(+r.dataset.fi, +r.dataset.pi);
  });
  HQVP.bindList($("proplist"), function (i) { S.sel = i; S.draft = null; }, act, render);
  HQVP.bindCams($("cams"), S, setHov, select);
  var buttons = {"b-prev": function () { show(S.pos - 1); }, "b-next": function () { show(S.pos + 1); }, "b-save": save,
    "b-download": download, "b-help": function () { $("help").hidden = !$("help").hidden; }, "b-mode": toggleMode,
    "b-fit": fitSelected, "b-flip": function () { act("accept", {turn: 180}); }, "b-size": sizeToTrack};
  Object.keys(buttons).forEach(function (id) { $(id).onclick = buttons[id]; });
  function toggleMode() { S.mode = S.mode === "track" ? "box" : "track"; render(); }
  ["f-class", "f-smin", "f-smax", "f-pts", "f-iou", "f-gt", "f-todo"].forEach(function (id) { $(id).addEventListener("change", applyFilters); });
  window.addEventListener("beforeunload", function (ev) { if (S.dirty) { ev.preventDefault(); ev.returnValue = ""; } });

  var KEYS = {ArrowRight: function () { show(S.pos + 1); }, n: function () { show(S.pos + 1); },
    ArrowLeft: function () { show(S.pos - 1); }, p: function () { show(S.pos - 1); },
    j: function (n) { if (n) select((S.sel + 1) % n); }, k: function (n) { if (n) select((S.sel - 1 + n) % n); },
    J: function (n) {  // the next box without a decision (its own or its track's)
      for (var s = 1; s <= n; s++) if (!eff(S.frame.proposals[(S.sel + s) % n]).d) return select((S.sel + s) % n);
      if (n) status("every box of this frame is decided");
    },
    a: function () { act("accept"); }, r: function () { act("reject"); }, x: function () { act("reject"); }, u: clear,
    y: function () { act("accept", {turn: 90}); }, t: function () { act("accept", {turn: 180}); },
    c: function () {
      var q = current(); if (!q) return;
      var j = IX.classes.indexOf(items()[S.sel].name);
      act("accept", {name: IX.classes[(j + 1) % IX.classes.length]});
    },
    A: function () {
      var p = S.frame; if (!p) return;
      p.proposals.forEach(function (q) { if (!eff(q).d) setDec(p.id, q.key, {action: "accept"}); });
    },
    m: toggleMode, g: fitSelected, L: sizeToTrack, "[": function () { rotateSelected(-1); },
    "]": function () { rotateSelected(1); }, "{": function () { rotateSelected(-10); }, "}": function () { rotateSelected(10); },
    s: save, f: function () { fitView(); render(); },
    "?": function () { $("help").hidden = !$("help").hidden; }, Escape: function () { $("help").hidden = true; }};
  document.addEventListener("keydown", function (ev) {
    var tag = (ev.target.tagName || "").toLowerCase();
    if ((tag === "input" || tag === "select") && ev.key !== "Escape") return;
    if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
    var n = S.frame ? S.frame.proposals.length : 0, k = ev.key;
    if (KEYS[k]) KEYS[k](n);
    else if (/^[1-9]$/.test(k) && +k <= IX.classes.length) act("accept", {name: IX.classes[+k - 1]});
    else return;
    ev.preventDefault();
  });

  /* -- start -- */
  $("runinfo").textContent = (IX.method || "") + " · " + IX.kind + " · " + IX.frames.length + " frames" +
    (IX.tracked ? " · " + Object.keys(TRACKS_OF).length + " tracks" : "") + " · " + IX.run;
  $("f-class").innerHTML += IX.classes.map(function (c, j) { return '<option value="' + j + '">' + HQVP.esc(c) + "</option>"; }).join("");
  $("b-size").hidden = $("b-mode").hidden = !IX.tracked;
  function start() { applyFilters(); timing.openMs = performance.now(); timing.ready = true; }
  if (served) {  // what the server saved, with this browser's unsaved changes on top
    HQVS.load(function (ok, base, rev) {
      S.mine = HQVS.prune(HQVS.stored(UNSAVED), IX.frames);
      S.rev = ok ? rev : null;
      S.dec = HQVS.prune(HQVS.overlay(base, S.mine), IX.frames);
      var n = HQVS.count(S.mine);
      S.dirty = n > 0;
      if (!ok) status("could not load the saved decisions: reload the page before saving", true);
      else if (n) status(n + " unsaved changes kept in this browser: save them");
      start();
    });
  } else start();
})();
