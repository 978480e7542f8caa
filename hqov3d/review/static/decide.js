/* hqov3d review page: what a decision is and does, as hqov3d/review/decisions.py reads it (window.HQVD).
   A decision: {action: "accept" | "reject", name?, yaw_offset?, box? (a proposal's, edited by hand), size? (a
   track's: [l, w, h] for every box of it)}. A proposal's own decision replaces its track's for that box. */
"use strict";
window.HQVD = (function () {
  var TRACKS = HQVS.TRACKS, MIN = 0.1;  // metres: the smallest edge an edit leaves

  function wrap(a) { a = (a + Math.PI) % (2 * Math.PI); if (a < 0) a += 2 * Math.PI; return a - Math.PI; }
  function r4(v) { return Math.round(v * 1e4) / 1e4; }
  function clampSize(v, max) { return Math.max(MIN, Math.min(max || 100, v)); }

  /* the decision that holds for proposal q ({key, track}) of frame fid, and whose: "proposal", "track" or "" */
  function effective(dec, fid, q) {
    var own = (dec[fid] || {})[q.key];
    if (own) return {d: own, by: "proposal"};
    var t = q.track != null ? (dec[TRACKS] || {})[q.track] : null;
    return t ? {d: t, by: "track"} : {d: null, by: ""};
  }
  /* (7,) box as decision d leaves it: the edited box; else turned by the yaw offset, then a track's size (about
     the centre in x and y, on the same bottom) */
  function boxOf(box, d) {
    if (!d) return box;
    if (d.box) return d.box.slice();
    var b = box.slice();
    if (d.yaw_offset) b[6] = wrap(b[6] + d.yaw_offset * Math.PI / 180);
    if (d.size) {
      var bottom = b[2] - b[5] / 2;
      b[3] = d.size[0]; b[4] = d.size[1]; b[5] = d.size[2]; b[2] = bottom + b[5] / 2;
    }
    return b;
  }
  /* decision d after action ("accept" / "reject") with extra {name} (ownName: the proposal's class: no change)
     or {turn: degrees}; an accept keeps d's edits, a reject drops them */
  function decide(d, action, extra, ownName) {
    d = d || {};
    var next = {action: action};
    if (action !== "accept") return next;
    if (d.name) next.name = d.name;
    if (d.yaw_offset) next.yaw_offset = d.yaw_offset;
    if (d.box) next.box = d.box.slice();
    if (d.size) next.size = d.size.slice();
    if (extra && "name" in extra) { if (extra.name === ownName) delete next.name; else next.name = extra.name; }
    if (extra && "turn" in extra) {
      if (next.box) next.box[6] = r4(wrap(next.box[6] + extra.turn * Math.PI / 180));
      else {
        var y = ((d.yaw_offset || 0) + extra.turn) % 360;
        if (y) next.yaw_offset = y; else delete next.yaw_offset;
      }
    }
    return next;
  }
  /* a track's decision t as proposal q's own (the start of a per-box override): its size becomes q's box */
  function fromTrack(t, q) {
    if (!t) return null;
    var d = {action: t.action};
    if (t.name) d.name = t.name;
    if (t.action === "accept" && t.size) d.box = boxOf(q.box, t).map(r4);
    else if (t.yaw_offset) d.yaw_offset = t.yaw_offset;
    return d;
  }
  /* decision d with the box edited to b (accepts; the box carries its own yaw), kept within what the file allows:
     edges of MIN to maxExtent metres, a centre within maxRange */
  function withBox(d, b, maxExtent, maxRange) {
    var c = function (v) { return Math.max(-(maxRange || 1000), Math.min(maxRange || 1000, v)); };
    var next = {action: "accept", box: [c(b[0]), c(b[1]), c(b[2]), clampSize(b[3], maxExtent), clampSize(b[4], maxExtent),
                                         clampSize(b[5], maxExtent), wrap(b[6])].map(r4)};
    if (d && d.name) next.name = d.name;
    return next;
  }
  /* track decision t with one size [l, w, h] for every box of the track (accepts) */
  function withSize(t, size, maxExtent) {
    var next = decide(t, "accept");
    next.size = size.map(function (v) { return r4(clampSize(v, maxExtent)); });
    return next;
  }
  /* a short label of decision d: "accept", "reject", "accept, truck, yaw +90°, edited" */
  function label(d) {
    if (!d) return "unreviewed";
    var parts = [d.action];
    if (d.name) parts.push(d.name);
    if (d.yaw_offset) parts.push("yaw +" + d.yaw_offset + "°");
    if (d.box) parts.push("box edited");
    if (d.size) parts.push("size " + d.size.map(function (v) { return v.toFixed(2); }).join(" x "));
    return parts.join(", ");
  }
  return {TRACKS: TRACKS, MIN: MIN, wrap: wrap, r4: r4, effective: effective, boxOf: boxOf, decide: decide,
          fromTrack: fromTrack, withBox: withBox, withSize: withSize, label: label};
})();
