"""The page of the HTML viewer (:mod:`occlu.viz.webview`): markup, style and a small hand-written 2D-canvas
perspective renderer (no library, no network). ``@@TITLE@@``, ``@@DATA@@`` (the scene JSON) and ``@@SCRIPT@@``
(:data:`VIEWER_JS`) are filled in by :func:`occlu.viz.webview.render_html`.

Controls: drag to orbit, shift-drag or right-drag to pan, wheel to zoom; the slider / space / arrow keys move in
time; hover a marker for its label, click it (or pick it in the list) to select it and draw its trajectory, the
strip under the slider showing its state per frame (gaps in the colour of their state), and (generated data) the
rays of the cameras that see it, the cameras that have it in view but are blocked dashed (to its true position:
a shifted marker is drawn where it was reported, and a dotted line joins the two). The address may
carry ``#frame=N&select=LABEL&labels=1&mesh=0&rays=0`` (frame index in the embedded frames), ``gap=N`` (the
start of the selected marker's N-th gap; "[" / "]" and the gap buttons step through them), and
``trail=S`` (the trajectory S seconds each side of the frame; default 2, 0 = all),
``yaw=&pitch=&zoom=&follow=1`` for the view (follow: the camera keeps the subject's markers centred); ``bench=N`` draws N frames and logs the milliseconds per frame.

Generated data comes with a body mesh (the bank's low-res mesh and one set of skinning matrices per frame): it is
skinned here, every frame, and drawn with the markers far to near (flat shaded, back faces culled); markers the
body hides stay visible as rings. After each draw ``<body>`` carries ``data-drawn`` (markers), ``data-triangles``
(body triangles), ``data-rays`` / ``data-blocked`` (rays drawn) and ``data-frame``, which the browser test reads.
"""
from __future__ import annotations

PAGE_TEMPLATE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>@@TITLE@@</title>
<style>
html,body{margin:0;height:100%;background:#16181d;color:#d8dbe2;font:13px system-ui,sans-serif;overflow:hidden}
#view{position:absolute;left:0;top:0;width:100%;height:calc(100% - 74px);display:block;cursor:grab}
#top{position:absolute;left:6px;top:4px;pointer-events:none;background:#16181db0;padding:4px 6px;border-radius:5px}
#top h1{font-size:15px;margin:0 0 2px 0;font-weight:600}
#top div{color:#9aa0ac}
#legend{position:absolute;right:10px;top:8px;background:#1f2229e0;padding:6px 9px;border-radius:5px}
#legend label{display:block;white-space:nowrap;margin:1px 0}
.sw{display:inline-block;width:10px;height:10px;border-radius:50%;margin-right:5px;vertical-align:-1px}
#bar{position:absolute;left:0;right:0;bottom:0;height:74px;background:#1f2229;padding:6px 10px;box-sizing:border-box}
#row{display:flex;align-items:center;gap:8px}
#slider{flex:1}
#strip{display:block;width:100%;height:14px;margin-top:5px;background:#101216;border-radius:2px}
#tip{position:absolute;pointer-events:none;background:#000c;padding:3px 6px;border-radius:3px;display:none;
white-space:nowrap}
#sel{max-width:170px}
button{background:#30343d;color:#d8dbe2;border:1px solid #454a55;border-radius:3px;padding:2px 9px}
#err{position:absolute;left:10px;bottom:82px;color:#ff6b6b;white-space:pre}
#status{margin-top:3px;color:#c8ccd4;max-width:60vw}
</style>
</head>
<body>
<canvas id="view"></canvas>
<div id="top"><h1 id="title"></h1><div id="subtitle"></div><div id="status"></div></div>
<div id="legend"></div>
<div id="tip"></div>
<div id="err"></div>
<div id="bar">
<div id="row">
<button id="play" title="play / pause (space)">&#9654;</button>
<input id="slider" type="range" min="0" max="0" value="0">
<span id="flabel"></span>
<select id="sel"><option value="-1">select a marker</option></select>
<button id="prevgap" title="the selected marker's previous gap ([)">&#9664; gap</button>
<button id="nextgap" title="the selected marker's next gap (])">gap &#9654;</button>
<label><input id="showlab" type="checkbox"> labels</label>
</div>
<canvas id="strip" height="14"></canvas>
</div>
<script id="scene-data" type="application/json">@@DATA@@</script>
<script>
@@SCRIPT@@
</script>
</body>
</html>
"""

VIEWER_JS = r"""
"use strict";
(function () {
  var errBox = document.getElementById("err");
  window.addEventListener("error", function (e) { errBox.textContent = "viewer error: " + e.message; });
  var D = JSON.parse(document.getElementById("scene-data").textContent);
  function b64(s, Type) {
    var bin = atob(s), n = bin.length, u = new Uint8Array(n);
    for (var i = 0; i < n; i++) u[i] = bin.charCodeAt(i);
    return Type === Uint8Array ? u : new Type(u.buffer);
  }
  var T = D.frames, M = D.markers, J = D.joint_count;
  var P = b64(D.positions, Float32Array), S = b64(D.state, Uint8Array);
  var JP = D.joints ? b64(D.joints, Float32Array) : null;
  var CC = D.camera_count ? b64(D.camera_count, Uint8Array) : null;
  var CSEEN = D.camera_seen ? b64(D.camera_seen, Uint8Array) : null;
  var CVIEW = D.camera_in_view ? b64(D.camera_in_view, Uint8Array) : null, NB = D.camera_bytes;
  var TRUE = {};  // t * M + m -> the true position of a marker drawn elsewhere (shifted)
  if (D.true_index) {
    var TI = b64(D.true_index, Uint32Array), TP = b64(D.true_positions, Float32Array);
    for (var q = 0; q < TI.length; q++) TRUE[TI[q]] = [TP[3 * q], TP[3 * q + 1], TP[3 * q + 2]];
  }
  function camBit(A, t, m, c) { return (A[(t * M + m) * NB + (c >> 3)] >> (c & 7)) & 1; }
  // the body mesh: rest vertices, skin indices / weights, faces, per-frame 3x4 skinning matrices
  var BODY = D.body, BV = 0, BF = 0, BK = 0, BJ = 0, BR, BI, BW, BFc, BM, bodyPos, bodyProj, skinned = -1;
  if (BODY) {
    BV = BODY.vertex_count; BF = BODY.face_count; BK = BODY.influences; BJ = BODY.bones;
    BR = b64(BODY.rest, Float32Array); BI = b64(BODY.skin_index, Uint8Array); BW = b64(BODY.skin_weight, Float32Array);
    BFc = b64(BODY.faces, BODY.face_dtype === "u2" ? Uint16Array : Uint32Array);
    BM = b64(BODY.matrices, Float32Array);
    bodyPos = new Float32Array(3 * BV); bodyProj = new Float32Array(3 * BV);
  }
  var SHADES = [];
  for (var q = 0; q <= 32; q++) {
    var k = 0.28 + 0.72 * q / 32;
    SHADES.push("rgb(" + Math.round(150 * k) + "," + Math.round(158 * k) + "," + Math.round(182 * k) + ")");
  }
  var colors = D.state_colors, names = D.state_names;
  var shown = names.map(function () { return true; });

  var canvas = document.getElementById("view"), ctx = canvas.getContext("2d");
  var strip = document.getElementById("strip"), sctx = strip.getContext("2d");
  var slider = document.getElementById("slider"), flabel = document.getElementById("flabel");
  var playBtn = document.getElementById("play"), sel = document.getElementById("sel");
  var tip = document.getElementById("tip"), showLab = document.getElementById("showlab");
  var statusBox = document.getElementById("status");
  document.getElementById("title").textContent = D.title;
  document.getElementById("subtitle").textContent = D.subtitle;
  slider.max = String(Math.max(0, T - 1));

  // camera: orbit about target, Z up
  var cam = {yaw: -1.2, pitch: 0.35, dist: Math.max(2.5, D.radius * 3.2), target: D.centre.slice(), fov: 0.9,
             pan: [0, 0, 0], follow: false};
  var frame = 0, playing = false, selected = -1, hover = -1, lastT = null, acc = 0;
  var W = 0, H = 0, dpr = window.devicePixelRatio || 1, proj = [];

  // legend with per-state counts over the embedded frames
  var counts = names.map(function () { return 0; });
  for (var i = 0; i < S.length; i++) if (isFinite(P[3 * i])) counts[S[i]]++;
  var legend = document.getElementById("legend");
  names.forEach(function (n, k) {
    var l = document.createElement("label");
    var cb = document.createElement("input"); cb.type = "checkbox"; cb.checked = true;
    cb.onchange = function () { shown[k] = cb.checked; draw(); };
    var sw = document.createElement("span"); sw.className = "sw"; sw.style.background = colors[k];
    l.appendChild(cb); l.appendChild(sw); l.appendChild(document.createTextNode(n + " (" + counts[k] + ")"));
    legend.appendChild(l);
  });
  function toggle(text, init, fn) {
    var l = document.createElement("label"), cb = document.createElement("input");
    cb.type = "checkbox"; cb.checked = init; cb.onchange = function () { fn(cb.checked); draw(); };
    l.appendChild(cb); l.appendChild(document.createTextNode(text)); legend.appendChild(l);
  }
  var showSkel = J > 0, showCams = D.cameras.length > 0, showTraj = true, showMesh = !!BODY, showRays = !!CSEEN;
  var opts = {}, step = D.frame_numbers.length > 1 ? D.frame_numbers[1] - D.frame_numbers[0] : 1;
  location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
    var p = kv.split("="); if (p[0]) opts[p[0]] = decodeURIComponent(p[1] || "");
  });
  if (opts.mesh === "0") showMesh = false;
  if (opts.rays === "0") showRays = false;
  var trail = "trail" in opts ? Math.max(0, parseFloat(opts.trail) || 0) : 2;  // seconds each side; 0: all frames
  if (BODY) toggle("body mesh (" + BF + " triangles)", showMesh, function (v) { showMesh = v; });
  if (J > 0) toggle("skeleton", true, function (v) { showSkel = v; });
  if (D.cameras.length) toggle("cameras (" + D.cameras.length + ")", true, function (v) { showCams = v; });
  if (CSEEN) toggle("camera rays", showRays, function (v) { showRays = v; });
  toggle(trail > 0 ? "trajectory (\u00b1" + trail + " s)" : "trajectory", true, function (v) { showTraj = v; });
  cam.follow = opts.follow === "1";
  toggle("follow the subject", cam.follow, function (v) {
    cam.follow = v; cam.pan = [0, 0, 0];
    if (!v) cam.target = D.centre.slice();
  });
  D.labels.forEach(function (n, k) {
    var o = document.createElement("option"); o.value = String(k); o.textContent = n; sel.appendChild(o);
  });

  function followTarget() {  // "follow": the target is the mean of this frame's markers (plus any panning)
    var c = [0, 0, 0], n = 0;
    for (var m = 0; m < M; m++) {
      var o = 3 * (frame * M + m);
      if (isFinite(P[o])) { c[0] += P[o]; c[1] += P[o + 1]; c[2] += P[o + 2]; n++; }
    }
    if (n) for (var i = 0; i < 3; i++) cam.target[i] = c[i] / n + cam.pan[i];
  }
  function basis() {
    if (cam.follow) followTarget();
    var cy = Math.cos(cam.yaw), sy = Math.sin(cam.yaw), cp = Math.cos(cam.pitch), sp = Math.sin(cam.pitch);
    var back = [cy * cp, sy * cp, sp];                 // from target towards the eye
    var eye = [cam.target[0] + back[0] * cam.dist, cam.target[1] + back[1] * cam.dist,
               cam.target[2] + back[2] * cam.dist];
    var right = [-sy, cy, 0];
    var up = [back[1] * right[2] - back[2] * right[1], back[2] * right[0] - back[0] * right[2],
              back[0] * right[1] - back[1] * right[0]];
    return {eye: eye, r: right, u: up, b: back, f: (H / 2) / Math.tan(cam.fov / 2)};
  }
  var B = null;
  function project(x, y, z) {  // -> [sx, sy, depth] or null behind the eye
    var dx = x - B.eye[0], dy = y - B.eye[1], dz = z - B.eye[2];
    var d = -(dx * B.b[0] + dy * B.b[1] + dz * B.b[2]);
    if (!(d > 0.05)) return null;
    var px = dx * B.r[0] + dy * B.r[1] + dz * B.r[2], py = dx * B.u[0] + dy * B.u[1] + dz * B.u[2];
    return [W / 2 + B.f * px / d, H / 2 - B.f * py / d, d];
  }
  function line(a, b) {
    var p = project(a[0], a[1], a[2]), q = project(b[0], b[1], b[2]);
    if (!p || !q) return;
    ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]);
  }
  function mk(t, m) { var o = 3 * (t * M + m); return [P[o], P[o + 1], P[o + 2]]; }

  function draw() {
    B = basis();
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "#16181d"; ctx.fillRect(0, 0, W, H);
    // floor grid, 0.5 m
    var e = Math.ceil(D.extent + 0.5);
    ctx.strokeStyle = "#2b2f38"; ctx.lineWidth = 1; ctx.beginPath();
    for (var g = -e; g <= e + 1e-9; g += 0.5) { line([g, -e, 0], [g, e, 0]); line([-e, g, 0], [e, g, 0]); }
    ctx.stroke();
    ctx.strokeStyle = "#4a3030"; ctx.beginPath(); line([0, 0, 0], [0.5, 0, 0]); ctx.stroke();
    ctx.strokeStyle = "#304a30"; ctx.beginPath(); line([0, 0, 0], [0, 0.5, 0]); ctx.stroke();
    if (showCams) {  // the cameras that see the selected marker (rays on) in the rays' yellow
      var sees = function (ci) {
        return showRays && CSEEN && selected >= 0 && isFinite(P[3 * (frame * M + selected)]) &&
               camBit(CSEEN, frame, selected, ci) === 1;
      };
      [false, true].forEach(function (lit) {
        ctx.strokeStyle = lit ? "#ffe066" : "#5c6a8a"; ctx.lineWidth = lit ? 1.5 : 1; ctx.beginPath();
        D.cameras.forEach(function (c, ci) {
          if (sees(ci) !== lit) return;
          for (var k = 0; k < 4; k++) { line(c.centre, c.corners[k]); line(c.corners[k], c.corners[(k + 1) % 4]); }
        });
        ctx.stroke();
      });
      ctx.font = "11px system-ui,sans-serif";
      D.cameras.forEach(function (c, ci) {
        var p = project(c.centre[0], c.centre[1], c.centre[2]);
        ctx.fillStyle = sees(ci) ? "#ffe066" : "#7d8bab";
        if (p) ctx.fillText(c.name, p[0] + 4, p[1] - 4);
      });
      ctx.lineWidth = 1;
    }
    // markers of this frame, and the body's front-facing triangles: drawn together far to near
    proj = [];
    for (var m = 0; m < M; m++) {
      var s = S[frame * M + m], x = mk(frame, m);
      if (!shown[s] || !isFinite(x[0])) continue;
      var p = project(x[0], x[1], x[2]);
      if (p) proj.push([p[0], p[1], p[2], m, s]);
    }
    var items = proj.map(function (q, i) { return [q[2], -1 - i]; }), tris = 0;
    if (BODY && showMesh) {
      if (skinned !== frame) skinBody(frame);
      for (var v = 0; v < BV; v++) {
        var pv = project(bodyPos[3 * v], bodyPos[3 * v + 1], bodyPos[3 * v + 2]);
        if (pv) { bodyProj[3 * v] = pv[0]; bodyProj[3 * v + 1] = pv[1]; bodyProj[3 * v + 2] = pv[2]; }
        else bodyProj[3 * v + 2] = -1;
      }
      for (var f = 0; f < BF; f++) {
        var a = BFc[3 * f], b = BFc[3 * f + 1], c = BFc[3 * f + 2];
        if (bodyProj[3 * a + 2] < 0 || bodyProj[3 * b + 2] < 0 || bodyProj[3 * c + 2] < 0) continue;
        var shade = faceShade(a, b, c);
        if (shade < 0) continue;  // facing away
        items.push([(bodyProj[3 * a + 2] + bodyProj[3 * b + 2] + bodyProj[3 * c + 2]) / 3, f, shade]);
      }
    }
    items.sort(function (a, b) { return b[0] - a[0]; });
    items.forEach(function (it) {
      if (it[1] < 0) { drawMarker(proj[-1 - it[1]], false); return; }
      // each triangle grown by half a pixel about its centre: no background through the anti-aliased seams
      var f = it[1], a = 3 * BFc[3 * f], b = 3 * BFc[3 * f + 1], c = 3 * BFc[3 * f + 2];
      var cx = (bodyProj[a] + bodyProj[b] + bodyProj[c]) / 3;
      var cy = (bodyProj[a + 1] + bodyProj[b + 1] + bodyProj[c + 1]) / 3;
      ctx.beginPath();
      grow(bodyProj[a], bodyProj[a + 1], cx, cy, true); grow(bodyProj[b], bodyProj[b + 1], cx, cy, false);
      grow(bodyProj[c], bodyProj[c + 1], cx, cy, false); ctx.closePath();
      ctx.fillStyle = SHADES[it[2]]; ctx.fill(); tris++;
    });
    if (showSkel && JP) {
      ctx.strokeStyle = "#e8e8e8"; ctx.lineWidth = tris ? 1.5 : 2; ctx.beginPath();
      var o = frame * J * 3;
      for (var j = 0; j < J; j++) {
        var pa = D.joint_parents[j];
        if (pa < 0) continue;
        var a = [JP[o + 3 * j], JP[o + 3 * j + 1], JP[o + 3 * j + 2]];
        var b = [JP[o + 3 * pa], JP[o + 3 * pa + 1], JP[o + 3 * pa + 2]];
        if (isFinite(a[0]) && isFinite(b[0])) line(a, b);
      }
      ctx.stroke();
    }
    if (selected >= 0 && showTraj) drawTrajectory(selected);
    var rays = selected >= 0 && showRays ? drawRays(selected) : [0, 0];
    // every marker once more as a ring (the ones the body hides show through), then highlights and labels
    ctx.font = "11px system-ui,sans-serif";
    proj.forEach(function (q) { if (tris) drawMarker(q, true); });
    proj.forEach(function (q) {
      var r = radius(q);
      if (q[3] === selected || q[3] === hover) {
        ctx.beginPath(); ctx.arc(q[0], q[1], r + 1, 0, 2 * Math.PI);
        ctx.lineWidth = 2; ctx.strokeStyle = "#ffffff"; ctx.stroke();
      }
      if (showLab.checked || q[3] === selected) { ctx.fillStyle = "#c8ccd4"; ctx.fillText(D.labels[q[3]], q[0] + r + 2, q[1] + 3); }
    });
    slider.value = String(frame);
    flabel.textContent = "frame " + D.frame_numbers[frame] + "  " + (D.frame_numbers[frame] / D.fps).toFixed(2) + " s";
    drawStrip();
    statusBox.textContent = selected >= 0 ? describe(selected, true) : "";
    var bd = document.body;
    bd.setAttribute("data-drawn", String(proj.length)); bd.setAttribute("data-triangles", String(tris));
    bd.setAttribute("data-rays", String(rays[0])); bd.setAttribute("data-blocked", String(rays[1]));
    bd.setAttribute("data-frame", String(frame));
  }

  function grow(x, y, cx, cy, first) {
    var dx = x - cx, dy = y - cy, k = 0.5 / (Math.sqrt(dx * dx + dy * dy) || 1);
    if (first) ctx.moveTo(x + dx * k, y + dy * k); else ctx.lineTo(x + dx * k, y + dy * k);
  }
  function radius(q) { return Math.max(2.5, Math.min(9, 0.018 * B.f / q[2])); }
  function drawMarker(q, ring) {
    ctx.beginPath(); ctx.arc(q[0], q[1], radius(q), 0, 2 * Math.PI);
    if (ring) { ctx.lineWidth = 1.3; ctx.strokeStyle = colors[q[4]]; ctx.stroke(); }
    else { ctx.fillStyle = colors[q[4]]; ctx.fill(); }
  }

  function skinBody(t) {  // linear blend skinning of the body mesh at embedded frame t
    var mo = t * BJ * 12;
    for (var v = 0; v < BV; v++) {
      var x = BR[3 * v], y = BR[3 * v + 1], z = BR[3 * v + 2], ox = 0, oy = 0, oz = 0;
      for (var k = 0; k < BK; k++) {
        var w = BW[v * BK + k];
        if (w === 0) continue;
        var o = mo + 12 * BI[v * BK + k];
        ox += w * (BM[o] * x + BM[o + 1] * y + BM[o + 2] * z + BM[o + 3]);
        oy += w * (BM[o + 4] * x + BM[o + 5] * y + BM[o + 6] * z + BM[o + 7]);
        oz += w * (BM[o + 8] * x + BM[o + 9] * y + BM[o + 10] * z + BM[o + 11]);
      }
      bodyPos[3 * v] = ox; bodyPos[3 * v + 1] = oy; bodyPos[3 * v + 2] = oz;
    }
    skinned = t;
  }

  function faceShade(a, b, c) {  // index into SHADES (headlight plus light from above), -1 for a back face
    var ax = bodyPos[3 * a], ay = bodyPos[3 * a + 1], az = bodyPos[3 * a + 2];
    var ux = bodyPos[3 * b] - ax, uy = bodyPos[3 * b + 1] - ay, uz = bodyPos[3 * b + 2] - az;
    var vx = bodyPos[3 * c] - ax, vy = bodyPos[3 * c + 1] - ay, vz = bodyPos[3 * c + 2] - az;
    var nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    var ex = B.eye[0] - ax, ey = B.eye[1] - ay, ez = B.eye[2] - az;
    var dot = nx * ex + ny * ey + nz * ez;
    if (dot <= 0) return -1;
    var nl = Math.sqrt(nx * nx + ny * ny + nz * nz) || 1, el = Math.sqrt(ex * ex + ey * ey + ez * ez) || 1;
    var k = 0.75 * dot / (nl * el) + 0.25 * Math.max(0, nz / nl);
    return Math.max(0, Math.min(32, Math.round(32 * k)));
  }

  function drawRays(m) {  // the rays of the cameras that see marker m now; in view but blocked: dashed
    if (!CSEEN) return [0, 0];
    var x = mk(frame, m), real = TRUE[frame * M + m];
    if (real) {  // drawn where it was reported: the rays go to where it is, a dotted line joins the two
      ctx.beginPath(); ctx.setLineDash([2, 3]); ctx.lineWidth = 1; ctx.strokeStyle = "#ffffff";
      line(real, x); ctx.stroke();
      var p = project(real[0], real[1], real[2]);
      if (p) { ctx.beginPath(); ctx.setLineDash([]); ctx.arc(p[0], p[1], 4, 0, 2 * Math.PI); ctx.stroke(); }
      x = real;
    }
    if (!isFinite(x[0])) return [0, 0];
    var seen = 0, blocked = 0;
    ctx.lineWidth = 1.5;
    D.cameras.forEach(function (cm, c) {
      var s = camBit(CSEEN, frame, m, c), v = camBit(CVIEW, frame, m, c);
      if (!s && !v) return;
      ctx.beginPath(); ctx.setLineDash(s ? [] : [5, 4]);
      ctx.strokeStyle = s ? "#ffe066" : "#b0506a";
      line(cm.centre, x); ctx.stroke();
      if (s) seen++; else blocked++;
    });
    ctx.setLineDash([]);
    return [seen, blocked];
  }

  function camNames(A, t, m, want) {
    var out = [];
    D.cameras.forEach(function (cm, c) { if (camBit(A, t, m, c) === want) out.push(cm.name); });
    return out;
  }
  var gapCache = {m: -1, runs: []};
  function gapRuns(m) {  // [first, last] embedded frames of each run of samples not in state 0 (or missing)
    if (gapCache.m === m) return gapCache.runs;
    var runs = [], start = -1;
    for (var t = 0; t <= T; t++) {
      var g = t < T && (S[t * M + m] !== 0 || !isFinite(P[3 * (t * M + m)]));
      if (g && start < 0) start = t;
      if (!g && start >= 0) { runs.push([start, t - 1]); start = -1; }
    }
    gapCache = {m: m, runs: runs};
    return runs;
  }
  function jumpGap(dir) {  // to the start of the selected marker's next (dir > 0) or previous gap
    if (selected < 0) return;
    var runs = gapRuns(selected), to = -1;
    if (dir > 0) {
      for (var i = 0; i < runs.length; i++) if (runs[i][0] > frame) { to = runs[i][0]; break; }
    } else {
      for (var k = runs.length - 1; k >= 0; k--) if (runs[k][0] < frame) { to = runs[k][0]; break; }
    }
    if (to >= 0) setFrame(to);
  }
  function gapWords(m) {  // "gap 3 of 12: frames 40-52" inside a gap, else "12 gaps"
    var runs = gapRuns(m);
    for (var i = 0; i < runs.length; i++) {
      if (runs[i][0] <= frame && frame <= runs[i][1])
        return "gap " + (i + 1) + " of " + runs.length + ": frames " + D.frame_numbers[runs[i][0]] + "\u2013" +
               D.frame_numbers[runs[i][1]];
    }
    return runs.length + (runs.length === 1 ? " gap" : " gaps");
  }

  function describe(m, long) {  // "LFSH · occluded · seen by 1 of 8 cameras (2 needed): cam3"
    var s = S[frame * M + m], txt = D.labels[m] + " · " + names[s];
    if (long) txt += " · " + gapWords(m);
    if (CC) {
      var n = CC[frame * M + m];
      txt += " · seen by " + n + (D.cameras.length ? " of " + D.cameras.length : "") + " cameras";
      if (D.min_cameras) txt += " (" + D.min_cameras + " needed)";
      if (s === 1 && D.min_cameras && n >= D.min_cameras) txt += ", dropped by the corruption model";
    }
    if (CSEEN && long) {
      var seenBy = camNames(CSEEN, frame, m, 1), blockedBy = [];
      D.cameras.forEach(function (cm, c) {
        if (camBit(CVIEW, frame, m, c) && !camBit(CSEEN, frame, m, c)) blockedBy.push(cm.name);
      });
      if (seenBy.length) txt += ": " + seenBy.join(", ");
      if (blockedBy.length) txt += " · in view but blocked: " + blockedBy.join(", ");
    }
    return txt;
  }

  function drawTrajectory(m) {  // the selected marker over the trail; samples not in state 0 are gaps
    var prev = null, style = null;  // consecutive segments of one style go into one path
    var half = trail > 0 ? Math.max(1, Math.round(trail * D.fps / step)) : T;
    ctx.lineWidth = 1.5;
    function flush() { if (style !== null) { ctx.stroke(); style = null; } }
    for (var t = Math.max(0, frame - half); t < Math.min(T, frame + half + 1); t++) {
      var x = mk(t, m), s = S[t * M + m];
      var p = isFinite(x[0]) ? project(x[0], x[1], x[2]) : null;
      if (p && prev) {
        var solid = s === 0 && prev[3] === 0, st = solid ? -1 : s;
        if (st !== style) {
          flush(); style = st; ctx.beginPath();
          ctx.strokeStyle = solid ? "#c9ced8" : colors[s]; ctx.setLineDash(solid ? [] : [4, 3]);
          ctx.moveTo(prev[0], prev[1]);
        }
        ctx.lineTo(p[0], p[1]);
      } else flush();
      prev = p ? [p[0], p[1], p[2], s] : null;
    }
    flush();
    ctx.setLineDash([]);
  }

  function drawStrip() {
    var w = strip.clientWidth, h = 14;
    if (strip.width !== Math.round(w * dpr)) { strip.width = Math.round(w * dpr); strip.height = Math.round(h * dpr); }
    sctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    sctx.fillStyle = "#101216"; sctx.fillRect(0, 0, w, h);
    var bw = w / Math.max(1, T);
    if (selected >= 0) {
      for (var t = 0, t0 = 0, c0 = null; t <= T; t++) {  // one rectangle per run of one colour
        var c = t < T ? (isFinite(P[3 * (t * M + selected)]) ? colors[S[t * M + selected]] : "#000000") : null;
        if (c !== c0) {
          if (c0 !== null) { sctx.fillStyle = c0; sctx.fillRect(t0 * bw, 2, Math.max(1, (t - t0) * bw + 0.5), h - 4); }
          c0 = c; t0 = t;
        }
      }
    } else {
      sctx.fillStyle = "#6b7280"; sctx.fillText("select a marker to see its gaps", 4, 11);
    }
    sctx.fillStyle = "#ffffff"; sctx.fillRect(frame * bw, 0, Math.max(1.5, bw), h);
  }

  function resize() {
    var r = canvas.getBoundingClientRect();
    W = r.width; H = r.height;
    canvas.width = Math.round(W * dpr); canvas.height = Math.round(H * dpr);
    draw();
  }

  function pick(ev) {
    var r = canvas.getBoundingClientRect(), x = ev.clientX - r.left, y = ev.clientY - r.top, best = -1, bd = 100;
    proj.forEach(function (q) { var d = (q[0] - x) * (q[0] - x) + (q[1] - y) * (q[1] - y); if (d < bd) { bd = d; best = q[3]; } });
    return best;
  }
  function setFrame(f) { frame = Math.max(0, Math.min(T - 1, f)); draw(); }
  function select(m) { selected = m; sel.value = String(m); draw(); }

  var drag = null;
  canvas.addEventListener("contextmenu", function (e) { e.preventDefault(); });
  canvas.addEventListener("mousedown", function (e) { drag = {x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2, moved: false}; });
  window.addEventListener("mouseup", function (e) {
    if (drag && !drag.moved && e.target === canvas) select(pick(e));
    drag = null;
  });
  canvas.addEventListener("mousemove", function (e) {
    if (drag) {
      var dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      if (Math.abs(dx) + Math.abs(dy) > 2) drag.moved = true;
      drag.x = e.clientX; drag.y = e.clientY;
      if (drag.pan) {
        var k = cam.dist / B.f;
        for (var i = 0; i < 3; i++) {
          var d = (-dx * B.r[i] + dy * B.u[i]) * k;
          cam.target[i] += d; cam.pan[i] += d;
        }
      } else {
        cam.yaw -= dx * 0.008;
        cam.pitch = Math.max(-1.45, Math.min(1.45, cam.pitch + dy * 0.008));
      }
      draw(); return;
    }
    var h = pick(e);
    if (h !== hover) { hover = h; draw(); }
    if (h >= 0) {
      tip.textContent = describe(h, false); tip.style.display = "block";
      tip.style.left = (e.clientX + 12) + "px"; tip.style.top = (e.clientY + 10) + "px";
    } else tip.style.display = "none";
  });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault(); cam.dist = Math.max(0.3, Math.min(200, cam.dist * Math.exp(e.deltaY * 0.001))); draw();
  }, {passive: false});
  slider.addEventListener("input", function () { setFrame(parseInt(slider.value, 10)); });
  sel.addEventListener("change", function () { select(parseInt(sel.value, 10)); });
  showLab.addEventListener("change", draw);
  strip.addEventListener("mousedown", function (e) {
    var r = strip.getBoundingClientRect(); setFrame(Math.floor((e.clientX - r.left) / r.width * T));
  });
  function togglePlay() {
    playing = !playing; playBtn.innerHTML = playing ? "&#10074;&#10074;" : "&#9654;"; lastT = null;
    if (playing) requestAnimationFrame(tick);
  }
  playBtn.addEventListener("click", togglePlay);
  document.getElementById("prevgap").addEventListener("click", function () { jumpGap(-1); });
  document.getElementById("nextgap").addEventListener("click", function () { jumpGap(1); });
  window.addEventListener("keydown", function (e) {
    if (e.target.tagName === "SELECT") return;
    if (e.key === " ") { e.preventDefault(); togglePlay(); }
    else if (e.key === "ArrowRight") setFrame(frame + 1);
    else if (e.key === "ArrowLeft") setFrame(frame - 1);
    else if (e.key === "]") jumpGap(1);
    else if (e.key === "[") jumpGap(-1);
  });
  function tick(now) {
    if (!playing) return;
    if (lastT !== null) {
      acc += (now - lastT) / 1000 * D.fps / step;
      if (acc >= 1) { var n = Math.floor(acc); acc -= n; frame = (frame + n) % T; draw(); }
    }
    lastT = now;
    requestAnimationFrame(tick);
  }
  window.addEventListener("resize", resize);
  // #frame=N&select=LABEL&labels=1 in the address: a shareable view
  if ("frame" in opts) frame = Math.max(0, Math.min(T - 1, parseInt(opts.frame, 10) || 0));
  if ("select" in opts) selected = D.labels.indexOf(opts.select);
  if ("gap" in opts && selected >= 0) {  // gap=N: the start of the selected marker's N-th gap
    var run = gapRuns(selected)[(parseInt(opts.gap, 10) || 1) - 1];
    if (run) frame = run[0];
  }
  if ("labels" in opts) showLab.checked = opts.labels === "1";
  if ("yaw" in opts) cam.yaw = parseFloat(opts.yaw) || cam.yaw;
  if ("pitch" in opts) cam.pitch = parseFloat(opts.pitch) || cam.pitch;
  if ("zoom" in opts) cam.dist /= parseFloat(opts.zoom) || 1;
  sel.value = String(selected);
  resize();
  document.title = D.title + " · viewer";
  console.log("viewer ready: " + T + " frames, " + M + " markers" + (BODY ? ", body mesh " + BF + " triangles" : "")
              + (CSEEN ? ", camera rays" : ""));
  if (opts.bench) {  // #bench=N: draw N frames in a row (skinning included) and log the time per frame
    var n = Math.max(1, parseInt(opts.bench, 10) || 100), t0 = performance.now(), f0 = frame;
    for (var b = 0; b < n; b++) { frame = (f0 + b) % T; draw(); }
    frame = f0; draw();
    console.log("viewer bench: " + ((performance.now() - t0) / n).toFixed(2) + " ms per frame over " + n + " frames");
  }
})();
"""
