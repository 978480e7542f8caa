/* hqov3d review page: geometry and drawing (bird's-eye view and camera overlays), plain canvas 2D.
   Boxes are [x, y, z_center, l, w, h, yaw] in the LiDAR frame; cameras carry K (3x3, for the downscaled image)
   and E (3x4 LiDAR -> camera), row-major. */
"use strict";
var HQV = (function () {
  var NEAR = 0.1;
  var EDGES = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];
  var LUT = (function () {  // height above the ground, -0.3 m to 3.2 m: slate blue to near white (boxes stand out)
    var out = [];
    for (var i = 0; i < 64; i++) {
      var t = i / 63;
      out.push([Math.round(60 + t * 170), Math.round(80 + t * 155), Math.round(130 + t * 115)]);
    }
    return out;
  })();

  /* LiDAR (x, y) -> box b's own frame (u along its heading, v to its left), and back */
  function toBox(b, x, y) {
    var c = Math.cos(b[6]), s = Math.sin(b[6]), dx = x - b[0], dy = y - b[1];
    return [dx * c + dy * s, -dx * s + dy * c];
  }
  function fromBox(b, u, v) {
    var c = Math.cos(b[6]), s = Math.sin(b[6]);
    return [b[0] + u * c - v * s, b[1] + u * s + v * c];
  }
  function footprint(b) {  // 4 BEV corners, front (+l/2) first
    var l = b[3] / 2, w = b[4] / 2;
    return [[l, w], [l, -w], [-l, -w], [-l, w]].map(function (d) { return fromBox(b, d[0], d[1]); });
  }
  function corners(b) {
    var fp = footprint(b), lo = b[2] - b[5] / 2, hi = b[2] + b[5] / 2, out = [];
    fp.forEach(function (p) { out.push([p[0], p[1], lo]); });
    fp.forEach(function (p) { out.push([p[0], p[1], hi]); });
    return out;
  }
  function inside(b, x, y) {
    var p = toBox(b, x, y);
    return Math.abs(p[0]) <= b[3] / 2 && Math.abs(p[1]) <= b[4] / 2;
  }
  function toCam(E, p) {
    return [E[0] * p[0] + E[1] * p[1] + E[2] * p[2] + E[3], E[4] * p[0] + E[5] * p[1] + E[6] * p[2] + E[7],
            E[8] * p[0] + E[9] * p[1] + E[10] * p[2] + E[11]];
  }
  function pix(K, q) {
    return [(K[0] * q[0] + K[1] * q[1] + K[2] * q[2]) / q[2], (K[3] * q[0] + K[4] * q[1] + K[5] * q[2]) / q[2]];
  }
  /* The box's edges in a camera's pixels, clipped at the near plane: [[u0, v0, u1, v1], ...] and their extent. */
  function projectBox(cam, b) {
    var cs = corners(b).map(function (p) { return toCam(cam.E, p); }), segs = [];
    EDGES.forEach(function (e) {
      var a = cs[e[0]], c = cs[e[1]];
      if (a[2] < NEAR && c[2] < NEAR) return;
      if (a[2] < NEAR || c[2] < NEAR) {
        var t = (NEAR - a[2]) / (c[2] - a[2]), m = [a[0] + t * (c[0] - a[0]), a[1] + t * (c[1] - a[1]), NEAR];
        if (a[2] < NEAR) a = m; else c = m;
      }
      var pa = pix(cam.K, a), pc = pix(cam.K, c);
      segs.push([pa[0], pa[1], pc[0], pc[1]]);
    });
    if (!segs.length) return null;
    var x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    segs.forEach(function (s) {
      x0 = Math.min(x0, s[0], s[2]); x1 = Math.max(x1, s[0], s[2]);
      y0 = Math.min(y0, s[1], s[3]); y1 = Math.max(y1, s[1], s[3]);
    });
    if (x1 < 0 || y1 < 0 || x0 > cam.w || y0 > cam.h) return null;
    return {segs: segs, ext: [Math.max(0, x0), Math.max(0, y0), Math.min(cam.w, x1), Math.min(cam.h, y1)]};
  }
  function decodePoints(p) {
    var bin = atob(p.b64), bytes = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Int16Array(bytes.buffer, 0, p.n * 3);
  }

  /* Bird's-eye view: view = {cx, cy, s} (metres at the centre, pixels per metre); x up, y left. */
  function bevToScreen(v, W, H, x, y) { return [W / 2 - (y - v.cy) * v.s, H / 2 - (x - v.cx) * v.s]; }
  function screenToBev(v, W, H, sx, sy) { return [v.cx - (sy - H / 2) / v.s, v.cy - (sx - W / 2) / v.s]; }

  function drawBev(canvas, frame, pts, view, items, gt, colors) {
    var dpr = window.devicePixelRatio || 1, W = Math.max(1, Math.round(canvas.clientWidth * dpr)),
        H = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== W || canvas.height !== H) { canvas.width = W; canvas.height = H; }
    var ctx = canvas.getContext("2d"), img = ctx.createImageData(W, H), d = img.data, s = view.s * dpr;
    for (var i = 3; i < d.length; i += 4) { d[i - 3] = 12; d[i - 2] = 13; d[i - 1] = 15; d[i] = 255; }
    var big = s > 10, cx = W / 2 + view.cy * s, cy = H / 2 + view.cx * s, g = (frame && frame.points.ground) || 0;
    for (var k = 0, n = pts.length; k < n; k += 3) {
      var px = (cx - pts[k + 1] * 0.01 * s) | 0, py = (cy - pts[k] * 0.01 * s) | 0;
      if (px < 0 || py < 0 || px >= W - 1 || py >= H - 1) continue;
      var z = pts[k + 2] * 0.01, li = Math.max(0, Math.min(63, ((z - g + 0.3) / 3.5 * 63) | 0)), c = LUT[li];
      var o = (py * W + px) * 4;
      d[o] = c[0]; d[o + 1] = c[1]; d[o + 2] = c[2];
      if (big) { d[o + 4] = c[0]; d[o + 5] = c[1]; d[o + 6] = c[2];
        o += W * 4; d[o] = c[0]; d[o + 1] = c[1]; d[o + 2] = c[2]; d[o + 4] = c[0]; d[o + 5] = c[1]; d[o + 6] = c[2]; }
    }
    ctx.putImageData(img, 0, 0);
    var vv = {cx: view.cx, cy: view.cy, s: s};
    ctx.strokeStyle = "#ffffff22"; ctx.lineWidth = 1;
    [10, 20, 40, 60].forEach(function (r) {
      var c0 = bevToScreen(vv, W, H, 0, 0);
      ctx.beginPath(); ctx.arc(c0[0], c0[1], r * s, 0, 2 * Math.PI); ctx.stroke();
    });
    var ego = bevToScreen(vv, W, H, 0, 0);
    ctx.fillStyle = "#fff"; ctx.beginPath();
    ctx.moveTo(ego[0], ego[1] - 7 * dpr); ctx.lineTo(ego[0] - 5 * dpr, ego[1] + 5 * dpr);
    ctx.lineTo(ego[0] + 5 * dpr, ego[1] + 5 * dpr); ctx.fill();
    function poly(b, color, width, dash, alpha, halo) {
      var fp = footprint(b).map(function (p) { return bevToScreen(vv, W, H, p[0], p[1]); });
      var mid = [(fp[0][0] + fp[1][0]) / 2, (fp[0][1] + fp[1][1]) / 2], ctr = bevToScreen(vv, W, H, b[0], b[1]);
      var path = function () {
        ctx.beginPath(); ctx.moveTo(fp[0][0], fp[0][1]);
        for (var j = 1; j < 4; j++) ctx.lineTo(fp[j][0], fp[j][1]);
        ctx.closePath(); ctx.moveTo(ctr[0], ctr[1]); ctx.lineTo(mid[0], mid[1]);
      };
      ctx.setLineDash(dash ? dash.map(function (x) { return x * dpr; }) : []);
      if (halo) { ctx.globalAlpha = 0.9; ctx.strokeStyle = "#fff"; ctx.lineWidth = (width + 3) * dpr; path(); ctx.stroke(); }
      ctx.globalAlpha = alpha; ctx.strokeStyle = color; ctx.lineWidth = width * dpr; path(); ctx.stroke();
      ctx.globalAlpha = 1; ctx.setLineDash([]);
    }
    gt.forEach(function (g) { poly(g.box, colors[g.name] || "#aaa", 1, [4, 3], 0.8, false); });
    items.forEach(function (it) {
      if (it.before) poly(it.before, "#ddd", 1, [1, 3], 0.9, false);
    });
    items.forEach(function (it) {
      poly(it.box, colors[it.name] || "#f0f", it.action === "accept" ? 2.5 : 1.6, it.action === "reject" ? [5, 4] : null,
           it.action === "reject" ? 0.45 : 1, it.hot);
    });
  }

  function drawCam(canvas, cam, items, gt, colors) {
    if (canvas.width !== cam.w || canvas.height !== cam.h) { canvas.width = cam.w; canvas.height = cam.h; }
    var ctx = canvas.getContext("2d"), lw = Math.max(1, cam.w / 500), hits = [];
    ctx.clearRect(0, 0, cam.w, cam.h);
    function lines(pr, color, width, dash, alpha, halo) {
      var path = function () { ctx.beginPath(); pr.segs.forEach(function (s) { ctx.moveTo(s[0], s[1]); ctx.lineTo(s[2], s[3]); }); };
      ctx.setLineDash(dash || []);
      if (halo) { ctx.globalAlpha = 0.9; ctx.strokeStyle = "#fff"; ctx.lineWidth = width + 3 * lw; path(); ctx.stroke(); }
      ctx.globalAlpha = alpha; ctx.strokeStyle = color; ctx.lineWidth = width; path(); ctx.stroke();
      ctx.globalAlpha = 1; ctx.setLineDash([]);
    }
    gt.forEach(function (g) {
      var pr = projectBox(cam, g.box);
      if (pr) lines(pr, colors[g.name] || "#aaa", lw, [4 * lw, 3 * lw], 0.75, false);
    });
    items.forEach(function (it, i) {
      var pr = projectBox(cam, it.box);
      if (!pr) return;
      hits.push({i: i, ext: pr.ext});
      lines(pr, colors[it.name] || "#f0f", (it.action === "accept" ? 2.2 : 1.5) * lw,
            it.action === "reject" ? [5 * lw, 4 * lw] : null, it.action === "reject" ? 0.5 : 1, it.hot);
    });
    return hits;
  }

  return {toBox: toBox, fromBox: fromBox, inside: inside, footprint: footprint, decodePoints: decodePoints, drawBev: drawBev,
          drawCam: drawCam, screenToBev: screenToBev, bevToScreen: bevToScreen, projectBox: projectBox};
})();
