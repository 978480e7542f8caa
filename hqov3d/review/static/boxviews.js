/* hqov3d review page: side and front views of the selected box, and "fit to points" (window.HQVB).
   Points near the box are taken into its own frame (u along its heading, v to its left, z up); the side view draws
   (u, z), the front view (v, z), orthographic, the box as a rectangle whose edges and inside can be dragged. */
"use strict";
window.HQVB = (function () {
  var MARGIN = 1.0, EDGE_PX = 7;

  /* points (Int16Array of x, y, z centimetres) within margin m of box b: Float32Array of [u, v, z, inside] */
  function local(pts, b, m) {
    var c = Math.cos(b[6]), s = Math.sin(b[6]), hl = b[3] / 2 + m, hw = b[4] / 2 + m, z0 = b[2] - b[5] / 2 - m,
        z1 = b[2] + b[5] / 2 + m, out = [], r = Math.hypot(hl, hw);
    for (var k = 0, n = pts.length; k < n; k += 3) {
      var dx = pts[k] * 0.01 - b[0], dy = pts[k + 1] * 0.01 - b[1];
      if (Math.abs(dx) > r || Math.abs(dy) > r) continue;  // most points: two compares
      var u = dx * c + dy * s, v = -dx * s + dy * c, z = pts[k + 2] * 0.01;
      if (Math.abs(u) > hl || Math.abs(v) > hw || z < z0 || z > z1) continue;
      var inside = Math.abs(u) <= b[3] / 2 && Math.abs(v) <= b[4] / 2 && Math.abs(z - b[2]) <= b[5] / 2;
      out.push(u, v, z, inside ? 1 : 0);
    }
    return new Float32Array(out);
  }
  /* box b shrunk to the returns inside it (same yaw); null with fewer than 2 */
  function fit(pts, b) {
    var loc = local(pts, b, 0), lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity], n = 0;
    for (var k = 0; k < loc.length; k += 4) {
      if (!loc[k + 3]) continue;
      n++;
      for (var a = 0; a < 3; a++) { lo[a] = Math.min(lo[a], loc[k + a]); hi[a] = Math.max(hi[a], loc[k + a]); }
    }
    if (n < 2) return null;
    var ctr = HQV.fromBox(b, (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2);
    return [ctr[0], ctr[1], (lo[2] + hi[2]) / 2, Math.max(HQVD.MIN, hi[0] - lo[0]),
            Math.max(HQVD.MIN, hi[1] - lo[1]), Math.max(HQVD.MIN, hi[2] - lo[2]), b[6]];
  }
  function margin(b) { return Math.max(MARGIN, 0.25 * Math.max(b[3], b[4], b[5])); }

  /* the view's transform for box b: axis 0 (side: u across) or 1 (front: v across); W x H CSS pixels */
  function transform(b, axis, W, H) {
    var m = margin(b), L = axis === 0 ? b[3] : b[4], s = Math.min(W / (L + 2 * m), H / (b[5] + 2 * m));
    return {axis: axis, s: s, W: W, H: H, zc: b[2], m: m};
  }
  function toPx(tr, h, z) { return [tr.W / 2 + h * tr.s, tr.H / 2 - (z - tr.zc) * tr.s]; }
  function fromPx(tr, x, y) { return [(x - tr.W / 2) / tr.s, tr.zc - (y - tr.H / 2) / tr.s]; }
  /* the box's extents in the view: [h0, h1, z0, z1]; its h is 0 at the box's centre of transform tr0 */
  function extents(b, axis) {
    var L = axis === 0 ? b[3] : b[4];
    return [-L / 2, L / 2, b[2] - b[5] / 2, b[2] + b[5] / 2];
  }

  /* draw the view of box b (colour) with the points loc (local()) onto canvas, in transform fixed where given (a
     drag keeps the view it started in, so the edge follows the pointer); returns {tr, drawn} */
  function draw(canvas, loc, b, axis, color, title, fixed) {
    var dpr = window.devicePixelRatio || 1, W = canvas.clientWidth, H = canvas.clientHeight;
    if (canvas.width !== Math.round(W * dpr) || canvas.height !== Math.round(H * dpr)) {
      canvas.width = Math.round(W * dpr); canvas.height = Math.round(H * dpr);
    }
    var ctx = canvas.getContext("2d"), tr = fixed || transform(b, axis, W, H), drawn = 0;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "#0c0d0f"; ctx.fillRect(0, 0, W, H);
    for (var k = 0; k < loc.length; k += 4) {
      var p = toPx(tr, loc[k + axis], loc[k + 2]);
      if (p[0] < 0 || p[1] < 0 || p[0] >= W || p[1] >= H) continue;
      ctx.fillStyle = loc[k + 3] ? "#ffd36b" : "#6f7f99";
      ctx.fillRect(p[0] - 1, p[1] - 1, 2, 2);
      drawn++;
    }
    var e = extents(b, axis), a = toPx(tr, e[0], e[3]), c = toPx(tr, e[1], e[2]);
    ctx.strokeStyle = color; ctx.lineWidth = 1.5; ctx.strokeRect(a[0], a[1], c[0] - a[0], c[1] - a[1]);
    if (axis === 0) {  // the heading: the front is to the right
      ctx.beginPath(); ctx.moveTo(c[0] - 6, (a[1] + c[1]) / 2); ctx.lineTo(c[0], (a[1] + c[1]) / 2); ctx.stroke();
    }
    ctx.fillStyle = "#aaa"; ctx.font = "11px system-ui, sans-serif";
    ctx.fillText(title + "  " + (axis === 0 ? "l" : "w") + " " + (axis === 0 ? b[3] : b[4]).toFixed(2) + "  h " +
                 b[5].toFixed(2) + "  bottom " + (b[2] - b[5] / 2).toFixed(2) + " m", 4, 12);
    return {tr: tr, drawn: drawn};
  }
  /* what a press at (x, y) CSS pixels grabs in the view of box b: "h0" / "h1" / "z0" / "z1" (an edge), "move"
     (inside) or null */
  function grab(tr, b, x, y) {
    var e = extents(b, tr.axis), a = toPx(tr, e[0], e[3]), c = toPx(tr, e[1], e[2]);
    var inY = y >= a[1] - EDGE_PX && y <= c[1] + EDGE_PX, inX = x >= a[0] - EDGE_PX && x <= c[0] + EDGE_PX;
    if (inY && Math.abs(x - a[0]) <= EDGE_PX) return "h0";
    if (inY && Math.abs(x - c[0]) <= EDGE_PX) return "h1";
    if (inX && Math.abs(y - a[1]) <= EDGE_PX) return "z1";
    if (inX && Math.abs(y - c[1]) <= EDGE_PX) return "z0";
    return x > a[0] && x < c[0] && y > a[1] && y < c[1] ? "move" : null;
  }
  /* box b0 (as it was when grabbed at (x0, y0)) after dragging part to (x, y), in the view of transform tr */
  function dragged(tr, b0, part, x0, y0, x, y) {
    var p0 = fromPx(tr, x0, y0), p = fromPx(tr, x, y), e = extents(b0, tr.axis), dh = 0, b = b0.slice();
    if (part === "move") { dh = p[0] - p0[0]; b[2] += p[1] - p0[1]; }
    if (part === "h0" || part === "h1") {
      var h0 = part === "h0" ? Math.min(p[0], e[1] - HQVD.MIN) : e[0];
      var h1 = part === "h1" ? Math.max(p[0], e[0] + HQVD.MIN) : e[1];
      b[tr.axis === 0 ? 3 : 4] = h1 - h0; dh = (h0 + h1) / 2;
    }
    if (part === "z0" || part === "z1") {
      var z0 = part === "z0" ? Math.min(p[1], e[3] - HQVD.MIN) : e[2];
      var z1 = part === "z1" ? Math.max(p[1], e[2] + HQVD.MIN) : e[3];
      b[5] = z1 - z0; b[2] = (z0 + z1) / 2;
    }
    var ctr = tr.axis === 0 ? HQV.fromBox(b0, dh, 0) : HQV.fromBox(b0, 0, dh);  // a shift across: along u or v
    b[0] = ctr[0]; b[1] = ctr[1];
    return b;
  }
  return {local: local, fit: fit, margin: margin, draw: draw, grab: grab, dragged: dragged, toPx: toPx};
})();
