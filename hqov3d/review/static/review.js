/* hqov3d review page: frame list, filters, per-frame loading, selection, decisions, saving.
   The index (window.HQOV3D_REVIEW_INDEX) lists frames; a frame's data file calls HQOV3D_REVIEW.frame(payload)
   when the page injects it (pages opened from disk cannot fetch JSON). Saving: saving.js (HQVS). */
"use strict";
(function () {
  var IX = window.HQOV3D_REVIEW_INDEX, $ = function (id) { return document.getElementById(id); };
  var served = /^https?:$/.test(location.protocol);
  var LSKEY = "hqov3d-review:" + (IX.fingerprint || "") + ":" + IX.run;  // two runs of one config stay apart
  var UNSAVED = LSKEY + ":unsaved";  // served: this browser's changes not saved yet (all its tabs')
  // dec: the decisions shown; mine: this page's changes since it loaded or saved; rev: the revision of the
  // server's file they are based on
  var S = {list: [], pos: -1, frame: null, pts: null, sel: -1, hov: -1, view: null, cache: {}, order: [],
           pending: {}, dec: {}, mine: {}, rev: null, dirty: false, t0: 0};
  var timing = window.__review = {openMs: null, firstFrameMs: null, steps: [], ready: false};
  var PROV_NAMES = [["camera", "camera"], ["cameras", "cameras"], ["box2d", "2D box"], ["score_2d", "2D score"],
    ["label", "2D label"], ["s_geo", "S_geo"], ["s_pts", "S_pts"], ["s_iou", "S_IoU"], ["s_total", "S_total"],
    ["clusters", "clusters"], ["merged_clusters", "clusters merged"], ["views", "views"],
    ["points_in_box", "points in box (proposed)"], ["range_m", "range (m)"], ["box_before", "box before refinement"],
    ["score_before", "score before refinement"], ["iou_pred", "predicted IoU"], ["refined", "refined (gate)"],
    ["track_id", "track id"], ["fit_gain", "fit gain"], ["candidates", "candidates"], ["seed", "seed"]];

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
  function decOf(fid, key) { return (S.dec[fid] || {})[key]; }
  function setDec(fid, key, d) {
    if (!S.dec[fid]) S.dec[fid] = {};
    if (d) S.dec[fid][key] = d; else delete S.dec[fid][key];
    if (!Object.keys(S.dec[fid]).length) delete S.dec[fid];
    (S.mine[fid] = S.mine[fid] || {})[key] = d || null;
    S.dirty = true;
    if (served) HQVS.keep(UNSAVED, fid, key, d || null);
    else try { localStorage.setItem(LSKEY, JSON.stringify(S.dec)); } catch (e) { /* private mode: memory only */ }
    status("unsaved changes");
    refreshRow(S.pos);
    render();
  }
  function decisionsFile() {
    return {schema: IX.schema, version: IX.version, run: {fingerprint: IX.fingerprint, path: IX.run}, decisions: S.dec};
  }
  function download() {
    var blob = new Blob([JSON.stringify(decisionsFile(), null, 1)], {type: "application/json"});
    var a = document.createElement("a");
    a.href = URL.createObjectURL(blob); a.download = "decisions.json";
    document.body.appendChild(a); a.click(); a.remove();
    S.dirty = false; status("downloaded decisions.json");
  }
  /* the save state line; bad: in red; offer: with a button that reloads the saved decisions */
  function status(text, bad, offer) {
    var el = $("savestate");
    el.textContent = text; el.className = bad ? "bad" : "";
    if (!offer) return;
    var b = document.createElement("button");
    b.id = "b-reload"; b.textContent = "reload saved decisions"; b.onclick = reloadSaved;
    b.title = "load what was saved meanwhile, with your unsaved changes on top";
    el.appendChild(document.createTextNode(" ")); el.appendChild(b);
  }
  function save() {
    if (!served) return download();
    var sent = JSON.parse(JSON.stringify(S.mine));
    HQVS.post(decisionsFile(), S.rev, function (code, r, rev) {
      if (code !== 200) {
        return status("NOT saved: " + (code ? r.error || "HTTP " + code : "the server is unreachable") +
                      (code === 409 || code === 428 ? "" : " (your changes stay in this browser; or download)"),
                      true, code === 409 || code === 428);
      }
      S.rev = rev;
      HQVS.keep(UNSAVED, null, null, null, sent);
      S.dirty = HQVS.count(HQVS.forget(S.mine, sent)) > 0;  // changes made while it was on its way stay unsaved
      status((S.dirty ? "saved (later changes not yet) to " : "saved to ") + r.path +
             (r.kept ? "; the earlier file did not fit this run and is kept as " + r.kept : ""));
    });
  }
  /* the decisions saved meanwhile (by another tab), with this page's unsaved changes on top */
  function reloadSaved() {
    HQVS.load(function (ok, base, rev) {
      if (!ok) return status("NOT reloaded: the server is unreachable (your changes stay in this browser)", true);
      S.rev = rev; S.dec = HQVS.prune(HQVS.overlay(base, S.mine), IX.frames);
      var n = HQVS.count(S.mine);
      S.dirty = n > 0;
      status(n ? "reloaded the saved decisions with your " + n + " unsaved changes on top: save again"
               : "reloaded the saved decisions");
      applyFilters();
    });
  }
  function act(action, extra) {
    var p = current(); if (!p) return;
    var d = decOf(S.frame.id, p.key) || {};
    var next = {action: action};
    if (action === "accept") {
      if (d.name) next.name = d.name;
      if (d.yaw_offset) next.yaw_offset = d.yaw_offset;
      if (extra && "name" in extra) { if (extra.name === p.name) delete next.name; else next.name = extra.name; }
      if (extra && "turn" in extra) {
        var y = ((d.yaw_offset || 0) + extra.turn) % 360;
        if (y) next.yaw_offset = y; else delete next.yaw_offset;
      }
    }
    setDec(S.frame.id, p.key, next);
  }

  /* -- frame list and filters -- */
  function filters() {
    return {cls: $("f-class").value, smin: +$("f-smin").value || 0, smax: $("f-smax").value === "" ? 1 : +$("f-smax").value,
            pts: +$("f-pts").value || 0, iou: +$("f-iou").value || 0, gt: $("f-gt").checked, todo: $("f-todo").checked};
  }
  function matches(row, f) {
    return (f.cls === "" || row[0] === +f.cls) && row[1] >= f.smin && row[1] <= f.smax &&
      (f.pts === 0 || (row[2] !== null && row[2] >= f.pts)) && (f.iou === 0 || (row[3] !== null && row[3] >= f.iou));
  }
  function reviewed(e) { var d = S.dec[e.id] || {}; return e.p.filter(function (r) { return d[r[4]]; }).length; }
  function applyFilters() {
    var f = filters(), propFilter = f.cls !== "" || f.smin > 0 || f.smax < 1 || f.pts > 0 || f.iou > 0, cur = S.list[S.pos];
    S.list = [];
    IX.frames.forEach(function (e, i) {
      if (f.gt && !e.gt) return;
      if (propFilter && !e.p.some(function (r) { return matches(r, f); })) return;
      if (f.todo && reviewed(e) === e.p.length) return;
      S.list.push(i);
    });
    var html = S.list.map(function (i, k) { return rowHtml(i, k); }).join("");
    $("frames").innerHTML = html;
    $("listinfo").textContent = S.list.length + " of " + IX.frames.length + " frames";
    var k = S.list.indexOf(cur);
    S.pos = -1;
    if (S.list.length) show(k >= 0 ? k : 0);
  }
  function rowHtml(i, k) {
    var e = IX.frames[i], r = reviewed(e), cls = "frow" + (k === S.pos ? " cur" : "") + (e.ok ? "" : " bad") +
        (e.p.length && r === e.p.length ? " done" : "");
    return '<div class="' + cls + '" data-k="' + k + '" title="' + esc(e.id) + '"><span class="c">' + r + "/" +
      e.p.length + (e.gt ? " · gt " + e.gt : "") + "</span>" + esc(e.id) + "</div>";
  }
  function refreshRow(k) {
    var el = $("frames").querySelector('[data-k="' + k + '"]');
    if (el) el.outerHTML = rowHtml(S.list[k], k);
  }
  function esc(s) { return String(s).replace(/[&<>"]/g, function (c) { return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]; }); }

  /* -- showing a frame -- */
  function show(k) {
    if (k < 0 || k >= S.list.length) return;
    var prev = S.pos; S.pos = k; refreshRow(prev); refreshRow(k);
    var el = $("frames").querySelector('[data-k="' + k + '"]');
    if (el) el.scrollIntoView({block: "nearest"});
    var e = IX.frames[S.list[k]], t0 = performance.now();
    $("frameinfo").textContent = (k + 1) + " / " + S.list.length + "  " + e.id;
    if (!e.ok) { S.frame = null; clearViews("this frame failed in the run: " + (e.error || "")); return; }
    load(e, function (p) {
      if (S.list[S.pos] !== S.list[k]) return;  // the user moved on
      if (!p) { S.frame = null; clearViews("no page data for this frame (" + e.f + ")"); return; }
      S.frame = p; S.pts = HQV.decodePoints(p.points); S.sel = p.proposals.length ? 0 : -1; S.hov = -1;
      if (!S.view) fitView();
      buildCams(p, t0);
      render();
      var dataMs = performance.now() - t0;
      timing.steps.push({frame: p.id, dataMs: dataMs, imagesMs: null});
      if (timing.firstFrameMs === null) timing.firstFrameMs = performance.now();
      var nx = S.list[k + 1];
      if (nx !== undefined && IX.frames[nx].ok) load(IX.frames[nx], function () {});  // prefetch
    });
  }
  function clearViews(msg) {
    $("cams").innerHTML = '<div style="padding:8px">' + esc(msg) + "</div>"; $("proplist").innerHTML = ""; $("prov").innerHTML = "";
    S.pts = new Int16Array(0); render();
  }
  function buildCams(p, t0) {
    var box = $("cams"), pending = 0, step = timing.steps.length;
    box.innerHTML = "";
    document.body.dataset.ready = "0";
    p.cameras.forEach(function (c, ci) {
      var div = document.createElement("div"); div.className = "cam";
      var cv = document.createElement("canvas"); cv.dataset.ci = ci;
      if (c.img) {
        var img = document.createElement("img"); pending++;
        img.onload = img.onerror = function () { if (--pending === 0) imagesDone(); };
        img.src = c.img; div.appendChild(img);
      } else {
        var ph = document.createElement("div"); ph.className = "noimg"; ph.style.aspectRatio = c.w + "/" + c.h; div.appendChild(ph);
      }
      div.appendChild(cv);
      var nm = document.createElement("span"); nm.className = "nm"; nm.textContent = c.name; div.appendChild(nm);
      cv.addEventListener("mousemove", function (ev) { camHover(ev, cv, c); });
      cv.addEventListener("mouseleave", function () { setHov(-1); });
      cv.addEventListener("click", function () { if (S.hov >= 0) select(S.hov); });
      box.appendChild(div);
    });
    function imagesDone() {
      var s = timing.steps[step]; if (s) s.imagesMs = performance.now() - t0;
      document.body.dataset.ready = "1"; document.body.dataset.frame = p.id;
    }
    if (!pending) setTimeout(imagesDone, 0);
  }
  function items() {
    var p = S.frame; if (!p) return [];
    return p.proposals.map(function (q, i) {
      var d = decOf(p.id, q.key) || {};
      return {box: HQV.turned(q.box, d.yaw_offset || 0), name: d.name || q.name, action: d.action,
              hot: i === S.sel || i === S.hov, before: i === S.sel && q.prov.box_before ? q.prov.box_before : null};
    });
  }
  function render() {
    var it = items(), gt = S.frame ? S.frame.gt : [];
    HQV.drawBev($("bev"), S.frame, S.pts || new Int16Array(0), S.view || {cx: 0, cy: 0, s: 5}, it, gt, IX.colors);
    S.camHits = [];
    document.querySelectorAll("#cams canvas").forEach(function (cv) {
      S.camHits[+cv.dataset.ci] = HQV.drawCam(cv, S.frame.cameras[+cv.dataset.ci], it, gt, IX.colors);
    });
    renderList(it); renderProv();
  }
  function renderList(it) {
    var p = S.frame; if (!p) return;
    var opts = IX.classes.map(function (c, j) { return '<option value="' + esc(c) + '">' + (j + 1) + " " + esc(c) + "</option>"; }).join("");
    $("proplist").innerHTML = p.proposals.map(function (q, i) {
      var d = decOf(p.id, q.key) || {}, name = d.name || q.name;
      return '<div class="prow' + (i === S.sel ? " sel" : "") + (i === S.hov ? " hov" : "") + (d.action ? " " + d.action : "") +
        '" data-i="' + i + '"><span class="sw" style="background:' + (IX.colors[name] || "#f0f") + '"></span><span class="nm">#' + i +
        " " + esc(name) + (d.name ? " (was " + esc(q.name) + ")" : "") + (d.yaw_offset ? " ↻" + d.yaw_offset + "°" : "") +
        " · " + q.score.toFixed(2) + '</span><button data-a="accept" title="accept (a)">✓</button><button data-a="reject" title="reject (r)">✗</button>' +
        '<button data-a="turn" title="turn 90° (y)">↻</button><select data-a="cls" title="class (c, 1-9)">' +
        opts.replace('value="' + esc(name) + '"', 'value="' + esc(name) + '" selected') + "</select></div>";
    }).join("") || '<div style="padding:8px;color:#999">no proposals in this frame</div>';
  }
  function fmt(v) {
    if (typeof v === "number") return Math.abs(v) >= 100 ? v.toFixed(1) : +v.toFixed(3) + "";
    if (Array.isArray(v)) return "[" + v.map(fmt).join(", ") + "]";
    if (v && typeof v === "object") return esc(JSON.stringify(v));
    return esc(String(v));
  }
  function renderProv() {
    var p = S.frame, i = S.hov >= 0 ? S.hov : S.sel;
    if (!p || i < 0 || !p.proposals[i]) { $("prov").innerHTML = ""; return; }
    var q = p.proposals[i], d = decOf(p.id, q.key) || {}, b = HQV.turned(q.box, d.yaw_offset || 0), rows = [];
    rows.push(["proposal", "#" + i + " " + esc(q.key)], ["class", esc(d.name || q.name) + (d.name ? " (was " + esc(q.name) + ")" : "")],
      ["score", fmt(q.score)], ["decision", d.action ? esc(d.action) + (d.yaw_offset ? ", yaw +" + d.yaw_offset + "°" : "") : "unreviewed"],
      ["points in box", q.pts], ["box x y z", fmt(b.slice(0, 3))], ["l w h", fmt(b.slice(3, 6))],
      ["yaw (deg)", fmt(b[6] * 180 / Math.PI)]);
    var seen = {};
    PROV_NAMES.forEach(function (kv) { if (kv[0] in q.prov) { rows.push([kv[1], fmt(q.prov[kv[0]])]); seen[kv[0]] = 1; } });
    Object.keys(q.prov).forEach(function (k) { if (!seen[k]) rows.push([esc(k), fmt(q.prov[k])]); });
    $("prov").innerHTML = "<table>" + rows.map(function (r) { return "<tr><td>" + r[0] + "</td><td>" + r[1] + "</td></tr>"; }).join("") + "</table>";
  }
  function current() { return S.frame && S.sel >= 0 ? S.frame.proposals[S.sel] : null; }
  function select(i) { S.sel = i; render(); }
  function setHov(i) { if (i !== S.hov) { S.hov = i; render(); } }
  function fitView() {
    var cv = $("bev"), r = 50;
    S.view = {cx: 0, cy: 0, s: Math.min(cv.clientWidth, cv.clientHeight) / (2 * r) || 5};
  }

  /* -- pointer input -- */
  function camHover(ev, cv, c) {
    var x = ev.offsetX * c.w / cv.clientWidth, y = ev.offsetY * c.h / cv.clientHeight, best = -1, area = Infinity;
    (S.camHits[+cv.dataset.ci] || []).forEach(function (h) {
      var e = h.ext, a = (e[2] - e[0]) * (e[3] - e[1]);
      if (x >= e[0] && x <= e[2] && y >= e[1] && y <= e[3] && a < area) { best = h.i; area = a; }
    });
    setHov(best);
  }
  var bev = $("bev"), drag = null;
  bev.addEventListener("mousedown", function (ev) { drag = {x: ev.clientX, y: ev.clientY, moved: false}; });
  window.addEventListener("mouseup", function () {
    if (drag && !drag.moved && S.hov >= 0) select(S.hov);
    drag = null;
  });
  bev.addEventListener("mousemove", function (ev) {
    if (drag) {
      var dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
      if (Math.abs(dx) + Math.abs(dy) > 2) drag.moved = true;
      if (drag.moved) { S.view.cy += dx / S.view.s; S.view.cx += dy / S.view.s; drag.x = ev.clientX; drag.y = ev.clientY; render(); }
      return;
    }
    if (!S.frame) return;
    var w = HQV.screenToBev(S.view, bev.clientWidth, bev.clientHeight, ev.offsetX, ev.offsetY), best = -1, area = Infinity;
    items().forEach(function (it, i) {
      var a = it.box[3] * it.box[4];
      if (HQV.inside(it.box, w[0], w[1]) && a < area) { best = i; area = a; }
    });
    setHov(best);
  });
  bev.addEventListener("mouseleave", function () { setHov(-1); });
  bev.addEventListener("wheel", function (ev) {
    ev.preventDefault();
    var w = HQV.screenToBev(S.view, bev.clientWidth, bev.clientHeight, ev.offsetX, ev.offsetY), f = Math.exp(-ev.deltaY * 0.0015);
    S.view.s = Math.max(0.5, Math.min(400, S.view.s * f));
    var w2 = HQV.screenToBev(S.view, bev.clientWidth, bev.clientHeight, ev.offsetX, ev.offsetY);
    S.view.cx += w[0] - w2[0]; S.view.cy += w[1] - w2[1]; render();
  }, {passive: false});
  window.addEventListener("resize", function () { render(); });
  $("frames").addEventListener("click", function (ev) { var r = ev.target.closest(".frow"); if (r) show(+r.dataset.k); });
  $("proplist").addEventListener("click", function (ev) {
    var r = ev.target.closest(".prow"); if (!r) return;
    S.sel = +r.dataset.i;
    var a = ev.target.dataset.a;
    if (a === "accept" || a === "reject") act(a);
    else if (a === "turn") act("accept", {turn: 90});
    else if (a !== "cls") render();
  });
  $("proplist").addEventListener("change", function (ev) {
    if (ev.target.dataset.a !== "cls") return;
    S.sel = +ev.target.closest(".prow").dataset.i; act("accept", {name: ev.target.value});
  });
  $("b-prev").onclick = function () { show(S.pos - 1); };
  $("b-next").onclick = function () { show(S.pos + 1); };
  $("b-save").onclick = save;
  $("b-download").onclick = download;
  $("b-help").onclick = function () { $("help").hidden = !$("help").hidden; };
  ["f-class", "f-smin", "f-smax", "f-pts", "f-iou", "f-gt", "f-todo"].forEach(function (id) { $(id).addEventListener("change", applyFilters); });
  window.addEventListener("beforeunload", function (ev) { if (S.dirty) { ev.preventDefault(); ev.returnValue = ""; } });

  document.addEventListener("keydown", function (ev) {
    var tag = (ev.target.tagName || "").toLowerCase();
    if ((tag === "input" || tag === "select") && ev.key !== "Escape") return;
    if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
    var p = S.frame, n = p ? p.proposals.length : 0, k = ev.key, done = true;
    if (k === "ArrowRight" || k === "n") show(S.pos + 1);
    else if (k === "ArrowLeft" || k === "p") show(S.pos - 1);
    else if (k === "j" && n) select((S.sel + 1) % n);
    else if (k === "k" && n) select((S.sel - 1 + n) % n);
    else if (k === "a") act("accept");
    else if (k === "r" || k === "x") act("reject");
    else if (k === "u") { var q = current(); if (q) setDec(p.id, q.key, null); }
    else if (k === "y") act("accept", {turn: 90});
    else if (k === "t") act("accept", {turn: 180});
    else if (k === "c" && current()) {
      var q2 = current(), d = decOf(p.id, q2.key) || {}, j = IX.classes.indexOf(d.name || q2.name);
      act("accept", {name: IX.classes[(j + 1) % IX.classes.length]});
    } else if (/^[1-9]$/.test(k) && +k <= IX.classes.length) act("accept", {name: IX.classes[+k - 1]});
    else if (k === "A" && p) p.proposals.forEach(function (q3) { if (!decOf(p.id, q3.key)) setDec(p.id, q3.key, {action: "accept"}); });
    else if (k === "s") save();
    else if (k === "f") { fitView(); render(); }
    else if (k === "?" || k === "Escape") $("help").hidden = k === "Escape" ? true : !$("help").hidden;
    else done = false;
    if (done) ev.preventDefault();
  });

  /* -- start -- */
  $("runinfo").textContent = (IX.method || "") + " · " + IX.kind + " · " + IX.frames.length + " frames · " + IX.run;
  $("f-class").innerHTML += IX.classes.map(function (c, j) { return '<option value="' + j + '">' + esc(c) + "</option>"; }).join("");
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
