/* hqov3d review page: editing the selected box by hand (window.HQVE). In the bird's-eye view: drag inside it to
   move it, a corner or an edge handle to resize it (the opposite corner or edge stays), the round handle ahead of
   it to rotate it; elsewhere a drag pans and a click selects. In the side and front views: drag an edge (length or
   width, height, bottom) or the inside. Numeric fields give exact values. A drag shows a draft and commits once, on
   release. The host (review.js) owns the state: see init(). */
"use strict";
window.HQVE = (function () {
  var HANDLE_PX = 7, ROT_PX = 22, H;

  function world(ev) { var c = H.bev; return HQV.screenToBev(H.view(), c.clientWidth, c.clientHeight, ev.offsetX, ev.offsetY); }
  function screen(x, y) { var c = H.bev; return HQV.bevToScreen(H.view(), c.clientWidth, c.clientHeight, x, y); }
  /* the handles of box b: [{kind: "corner" | "edge" | "rotate", su, sv, x, y (CSS px)}] */
  function handles(b) {
    var out = [];
    [[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 0], [-1, 0], [0, 1], [0, -1]].forEach(function (g) {
      var w = HQV.fromBox(b, g[0] * b[3] / 2, g[1] * b[4] / 2), p = screen(w[0], w[1]);
      out.push({kind: g[0] && g[1] ? "corner" : "edge", su: g[0], sv: g[1], x: p[0], y: p[1]});
    });
    var f = HQV.fromBox(b, b[3] / 2, 0), c = screen(b[0], b[1]), p = screen(f[0], f[1]), d = Math.hypot(p[0] - c[0], p[1] - c[1]) || 1;
    out.push({kind: "rotate", x: p[0] + (p[0] - c[0]) / d * ROT_PX, y: p[1] + (p[1] - c[1]) / d * ROT_PX});
    return out;
  }
  function drawHandles(b) {
    var c = H.bev, dpr = window.devicePixelRatio || 1, ctx = c.getContext("2d");
    ctx.save(); ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    handles(b).forEach(function (h) {
      ctx.beginPath();
      if (h.kind === "rotate") ctx.arc(h.x, h.y, 5, 0, 2 * Math.PI); else ctx.rect(h.x - 4, h.y - 4, 8, 8);
      ctx.fillStyle = h.kind === "rotate" ? "#6cf" : "#fff"; ctx.fill();
      ctx.strokeStyle = "#000"; ctx.lineWidth = 1; ctx.stroke();
    });
    ctx.restore();
  }
  /* box b0 after dragging grabbed part g (a handle, or {kind: "move", x0, y0} in metres) to world point w */
  function dragged(b0, g, w) {
    var b = b0.slice();
    if (g.kind === "move") { b[0] += w[0] - g.x0; b[1] += w[1] - g.y0; return b; }
    if (g.kind === "rotate") { b[6] = Math.atan2(w[1] - b0[1], w[0] - b0[0]); return b; }
    var m = HQV.toBox(b0, w[0], w[1]), fu = -g.su * b0[3] / 2, fv = -g.sv * b0[4] / 2, cu = 0, cv = 0;
    if (g.su) { b[3] = Math.max(HQVD.MIN, g.su * (m[0] - fu)); cu = fu + g.su * b[3] / 2; }
    if (g.sv) { b[4] = Math.max(HQVD.MIN, g.sv * (m[1] - fv)); cv = fv + g.sv * b[4] / 2; }
    var ctr = HQV.fromBox(b0, cu, cv);
    b[0] = ctr[0]; b[1] = ctr[1];
    return b;
  }

  var drag = null;  // {kind: "pan" | "edit" | "view", ...}
  function down(ev) {
    var sel = H.selected(), x = ev.offsetX, y = ev.offsetY;
    if (sel) {
      var hit = handles(sel).filter(function (h) { return Math.hypot(h.x - x, h.y - y) <= HANDLE_PX; })[0], w = world(ev);
      if (!hit && HQV.inside(sel, w[0], w[1])) hit = {kind: "move", x0: w[0], y0: w[1]};
      if (hit) { drag = {kind: "edit", g: hit, b0: sel, moved: false}; ev.preventDefault(); return; }
    }
    drag = {kind: "pan", x: ev.clientX, y: ev.clientY, moved: false};
  }
  function move(ev) {
    if (drag && drag.kind === "edit") { drag.moved = true; H.draft(dragged(drag.b0, drag.g, world(ev))); return; }
    if (drag && drag.kind === "pan") {
      var dx = ev.clientX - drag.x, dy = ev.clientY - drag.y, v = H.view();
      if (Math.abs(dx) + Math.abs(dy) > 2) drag.moved = true;
      if (drag.moved) { v.cy += dx / v.s; v.cx += dy / v.s; drag.x = ev.clientX; drag.y = ev.clientY; H.render(); }
      return;
    }
    if (drag) return;
    var w = world(ev), best = -1, area = Infinity;
    H.items().forEach(function (it, i) {
      var a = it.box[3] * it.box[4];
      if (HQV.inside(it.box, w[0], w[1]) && a < area) { best = i; area = a; }
    });
    H.setHov(best);
  }
  function up() {
    var d = drag; drag = null;
    if (!d) return;
    if ((d.kind === "edit" || d.kind === "view") && d.moved) return H.commit(H.draftBox());
    if (d.kind === "view") return;
    if (!d.moved && H.hov() >= 0) H.select(H.hov());
  }
  /* a side or front view canvas: axis 0 or 1; tr() its last transform */
  function bindView(canvas, tr) {
    canvas.addEventListener("mousedown", function (ev) {
      var b = H.selected(), t = tr();
      if (!b || !t) return;
      var part = HQVB.grab(t, b, ev.offsetX, ev.offsetY);
      if (part) { drag = {kind: "view", part: part, t: t, b0: b, x0: ev.offsetX, y0: ev.offsetY, moved: false}; ev.preventDefault(); }
    });
  }

  var FIELDS = [["x", 0, 1], ["y", 1, 1], ["z", 2, 1], ["l", 3, 1], ["w", 4, 1], ["h", 5, 1], ["yaw°", 6, 180 / Math.PI]];
  /* the numeric fields of box b into element el (left alone while one of them has the focus) */
  function fields(el, b) {
    if (el.contains(document.activeElement)) return;
    if (!b) { el.innerHTML = ""; return; }
    el.innerHTML = FIELDS.map(function (f) {
      return '<label>' + f[0] + ' <input type="number" step="' + (f[1] === 6 ? 1 : 0.05) + '" data-j="' + f[1] +
        '" value="' + +(b[f[1]] * f[2]).toFixed(f[1] === 6 ? 2 : 3) + '"></label>';
    }).join("");
  }
  function fieldChanged(ev) {
    var j = ev.target.dataset.j, b = H.selected(), v = parseFloat(ev.target.value);
    if (j === undefined || !b) return;
    if (!isFinite(v)) return H.status("not a number: " + ev.target.value, true);
    b = b.slice(); b[+j] = +j === 6 ? v * Math.PI / 180 : v;
    if (+j >= 3 && +j <= 5 && !(v > 0)) return H.status("a box's size must be positive", true);
    H.commit(b);
  }

  /* host: {bev, view(), items(), selected() (the selected box as shown, or null), hov(), setHov(i), select(i),
     draft(box), draftBox(), commit(box), render(), status(text, bad)} */
  function init(host, sideCanvas, frontCanvas, fieldsEl, trs) {
    H = host;
    H.bev.addEventListener("mousedown", down);
    H.bev.addEventListener("mousemove", move);
    window.addEventListener("mouseup", up);
    H.bev.addEventListener("mouseleave", function () { if (!drag) H.setHov(-1); });
    bindView(sideCanvas, function () { return trs()[0]; });
    bindView(frontCanvas, function () { return trs()[1]; });
    window.addEventListener("mousemove", function (ev) {  // on the window: a view drag may leave its canvas
      if (!drag || drag.kind !== "view") return;
      var r = (drag.t.axis === 0 ? sideCanvas : frontCanvas).getBoundingClientRect();
      drag.moved = true;
      H.draft(HQVB.dragged(drag.t, drag.b0, drag.part, drag.x0, drag.y0, ev.clientX - r.left, ev.clientY - r.top));
    });
    fieldsEl.addEventListener("change", fieldChanged);
  }
  /* the transform a side or front view drag started in (null: no such drag) */
  function viewDrag() { return drag && drag.kind === "view" ? drag.t : null; }
  return {init: init, drawHandles: drawHandles, fields: fields, handles: handles, screen: screen, viewDrag: viewDrag};
})();
