/* hqov3d review page: the run's tracks (window.HQVT). A tracked run (hqov3d track) gives each box a track id;
   index.js rows carry it (row[5]). The strip lists the selected box's track: per frame its score, points in the box
   and the decision that holds; a click shows that frame with the track's box selected. */
"use strict";
window.HQVT = (function () {
  /* track id -> [[frame index in frames, proposal index], ...] in the frames' order */
  function index(frames) {
    var out = {};
    frames.forEach(function (e, fi) {
      e.p.forEach(function (r, pi) { if (r[5] != null) (out[r[5]] = out[r[5]] || []).push([fi, pi]); });
    });
    return out;
  }
  function mark(d) { return !d ? "·" : d.action === "reject" ? "✗" : d.box || d.size ? "✎" : "✓"; }

  /* the strip's HTML for track tid: members ([[fi, pi], ...]), frames (IX.frames), dec (the decisions map),
     at: [fi, pi] shown now, mode: "track" or "box" (what a key decides) */
  function strip(tid, members, frames, dec, at, mode) {
    var td = (dec[HQVD.TRACKS] || {})[tid], own = 0;
    var rows = members.map(function (m) {
      var e = frames[m[0]], r = e.p[m[1]], eff = HQVD.effective(dec, e.id, {key: r[4], track: r[5]});
      if (eff.by === "proposal") own++;
      var cur = at && at[0] === m[0] && at[1] === m[1];
      return '<div class="trow' + (cur ? " cur" : "") + (eff.d ? " " + eff.d.action : "") + '" data-fi="' + m[0] +
        '" data-pi="' + m[1] + '" title="' + HQVP.esc(e.id) + " · " + HQVP.esc(HQVD.label(eff.d)) +
        (eff.by === "proposal" ? " (this box's own decision)" : "") + '"><span class="mk">' + mark(eff.d) +
        (eff.by === "proposal" ? "*" : "") + "</span> #" + (m[0] + 1) + " · " + r[1].toFixed(2) + " · " +
        (r[2] === null ? "?" : r[2]) + " pts</div>";
    }).join("");
    return '<div id="trackhead"><b>track ' + HQVP.esc(tid) + "</b> · " + members.length + " frames · " +
      HQVP.esc(HQVD.label(td)) + (own ? " · " + own + " own*" : "") + '<br><span class="hint">keys decide the ' +
      (mode === "track" ? "whole track" : "selected box only") + " (m switches)</span></div>" +
      '<div id="trackrows">' + rows + "</div>";
  }
  /* the proposal of track tid in frame entry e (its index), or -1 */
  function inFrame(e, tid) {
    for (var i = 0; i < e.p.length; i++) if (e.p[i][5] === tid) return i;
    return -1;
  }
  return {index: index, strip: strip, inFrame: inFrame};
})();
