/* hqov3d review page: the side panels and the camera strip (window.HQVP): the frame's proposal list, the selected
   proposal's provenance, the filters, the camera images with their overlays. review.js holds the state. */
"use strict";
window.HQVP = (function () {
  var PROV_NAMES = [["camera", "camera"], ["cameras", "cameras"], ["box2d", "2D box"], ["score_2d", "2D score"],
    ["label", "2D label"], ["s_geo", "S_geo"], ["s_pts", "S_pts"], ["s_iou", "S_IoU"], ["s_total", "S_total"],
    ["clusters", "clusters"], ["merged_clusters", "clusters merged"], ["views", "views"],
    ["points_in_box", "points in box (proposed)"], ["range_m", "range (m)"], ["box_before", "box before refinement"],
    ["score_before", "score before refinement"], ["iou_pred", "predicted IoU"], ["refined", "refined (gate)"],
    ["track_id", "track id"], ["fit_gain", "fit gain"], ["candidates", "candidates"], ["seed", "seed"]];

  function esc(s) {
    return String(s).replace(/[&<>"]/g, function (c) { return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]; });
  }
  function fmt(v) {
    if (typeof v === "number") return Math.abs(v) >= 100 ? v.toFixed(1) : +v.toFixed(3) + "";
    if (Array.isArray(v)) return "[" + v.map(fmt).join(", ") + "]";
    if (v && typeof v === "object") return esc(JSON.stringify(v));
    return esc(String(v));
  }
  /* the frame's proposals (items: as shown, review.js items()) into el */
  function list(el, frame, items, sel, hov, classes, colors) {
    var opts = classes.map(function (c, j) { return '<option value="' + esc(c) + '">' + (j + 1) + " " + esc(c) + "</option>"; }).join("");
    el.innerHTML = frame.proposals.map(function (q, i) {
      var it = items[i], d = it.d || {}, name = it.name;
      return '<div class="prow' + (i === sel ? " sel" : "") + (i === hov ? " hov" : "") + (d.action ? " " + d.action : "") +
        (it.by === "track" ? " bytrack" : "") + '" data-i="' + i + '"><span class="sw" style="background:' +
        (colors[name] || "#f0f") + '"></span><span class="nm">#' + i + " " + esc(name) +
        (d.name ? " (was " + esc(q.name) + ")" : "") + (d.yaw_offset ? " ↻" + d.yaw_offset + "°" : "") +
        (d.box || d.size ? " ✎" : "") + (it.by === "track" ? " [track]" : "") + " · " + q.score.toFixed(2) +
        '</span><button data-a="accept" title="accept (a)">✓</button><button data-a="reject" title="reject (r)">✗</button>' +
        '<button data-a="turn" title="turn 90° (y)">↻</button><select data-a="cls" title="class (c, 1-9)">' +
        opts.replace('value="' + esc(name) + '"', 'value="' + esc(name) + '" selected') + "</select></div>";
    }).join("") || '<div style="padding:8px;color:#999">no proposals in this frame</div>';
  }
  /* clicks and class changes in the list: setSel(i) selects, act(action, extra) decides, render() redraws */
  function bindList(el, setSel, act, render) {
    el.addEventListener("click", function (ev) {
      var r = ev.target.closest(".prow"); if (!r) return;
      setSel(+r.dataset.i);
      var a = ev.target.dataset.a;
      if (a === "accept" || a === "reject") act(a);
      else if (a === "turn") act("accept", {turn: 90});
      else if (a !== "cls") render();
    });
    el.addEventListener("change", function (ev) {
      if (ev.target.dataset.a !== "cls") return;
      setSel(+ev.target.closest(".prow").dataset.i); act("accept", {name: ev.target.value});
    });
  }
  /* the provenance of proposal i (as shown: items[i]) into el */
  function prov(el, frame, items, i) {
    if (!frame || i < 0 || !frame.proposals[i]) { el.innerHTML = ""; return; }
    var q = frame.proposals[i], it = items[i], d = it.d, b = it.box, rows = [];
    rows.push(["proposal", "#" + i + " " + esc(q.key)], ["class", esc(it.name) + (d && d.name ? " (was " + esc(q.name) + ")" : "")],
      ["score", fmt(q.score)], ["decision", esc(HQVD.label(d)) + (it.by === "track" ? " (the track's)" : "")],
      ["points in box", q.pts], ["box x y z", fmt(b.slice(0, 3))], ["l w h", fmt(b.slice(3, 6))],
      ["yaw (deg)", fmt(b[6] * 180 / Math.PI)]);
    var seen = {};
    PROV_NAMES.forEach(function (kv) { if (kv[0] in q.prov) { rows.push([kv[1], fmt(q.prov[kv[0]])]); seen[kv[0]] = 1; } });
    Object.keys(q.prov).forEach(function (k) { if (!seen[k]) rows.push([esc(k), fmt(q.prov[k])]); });
    el.innerHTML = "<table>" + rows.map(function (r) { return "<tr><td>" + r[0] + "</td><td>" + r[1] + "</td></tr>"; }).join("") + "</table>";
  }
  /* the frame's camera images and overlay canvases into #cams; body's data-ready turns "1" once images are in */
  function buildCams(p, t0, timing) {
    var box = document.getElementById("cams"), pending = 0, step = timing.steps.length;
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
      box.appendChild(div);
    });
    function imagesDone() {
      var s = timing.steps[step]; if (s) s.imagesMs = performance.now() - t0;
      document.body.dataset.ready = "1"; document.body.dataset.frame = p.id;
    }
    if (!pending) setTimeout(imagesDone, 0);
  }
  /* hovering and clicking boxes on the camera images (S.camHits: per camera the drawn boxes' extents) */
  function bindCams(el, S, setHov, select) {
    el.addEventListener("mousemove", function (ev) {
      var cv = ev.target; if (cv.tagName !== "CANVAS" || !S.frame) return;
      var c = S.frame.cameras[+cv.dataset.ci], x = ev.offsetX * c.w / cv.clientWidth, y = ev.offsetY * c.h / cv.clientHeight;
      var best = -1, area = Infinity;
      (S.camHits[+cv.dataset.ci] || []).forEach(function (h) {
        var e = h.ext, a = (e[2] - e[0]) * (e[3] - e[1]);
        if (x >= e[0] && x <= e[2] && y >= e[1] && y <= e[3] && a < area) { best = h.i; area = a; }
      });
      setHov(best);
    });
    el.addEventListener("mouseout", function (ev) { if (ev.target.tagName === "CANVAS") setHov(-1); });
    el.addEventListener("click", function (ev) { if (ev.target.tagName === "CANVAS" && S.hov >= 0) select(S.hov); });
  }
  /* the filter fields' values, and whether an index row ([class, score, points, IoU, key, track]) passes them */
  function filters() {
    var v = function (id) { return document.getElementById(id); };
    return {cls: v("f-class").value, smin: +v("f-smin").value || 0, smax: v("f-smax").value === "" ? 1 : +v("f-smax").value,
            pts: +v("f-pts").value || 0, iou: +v("f-iou").value || 0, gt: v("f-gt").checked, todo: v("f-todo").checked};
  }
  function matches(row, f) {
    return (f.cls === "" || row[0] === +f.cls) && row[1] >= f.smin && row[1] <= f.smax &&
      (f.pts === 0 || (row[2] !== null && row[2] >= f.pts)) && (f.iou === 0 || (row[3] !== null && row[3] >= f.iou));
  }
  return {esc: esc, list: list, bindList: bindList, prov: prov, buildCams: buildCams, bindCams: bindCams,
          filters: filters, matches: matches};
})();
