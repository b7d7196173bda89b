// delta-companion live view: polls /state, draws the drone, the arm and the goal on a canvas.
// Frames: world = NED, body = FRD, base = the arm's base (x toward leg 1, z up); metres;
// quaternions (w, x, y, z). The knees follow thesis eq. 3.28 with the full base radius R:
// knee_i = ((R + L cos th_i) cos a_i, (R + L cos th_i) sin a_i, -L sin th_i).
"use strict";

const LEG_A = [0, 2 * Math.PI / 3, 4 * Math.PI / 3];
const EL = 25 * Math.PI / 180;          // camera elevation
const D = [Math.SQRT1_2, Math.SQRT1_2]; // looking north-east (from the south-west), ENU (e, n)
const SCALE = 700;                      // px per metre
let frames = 0;

function rot(q, v) {
  const [w, x, y, z] = q;
  const [vx, vy, vz] = v;
  // t = 2 q_vec x v ; v' = v + w t + q_vec x t
  const tx = 2 * (y * vz - z * vy), ty = 2 * (z * vx - x * vz), tz = 2 * (x * vy - y * vx);
  return [vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz),
          vz + w * tz + (x * ty - y * tx)];
}
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];

function scene(s) {
  const g = s.geometry, m = s.mount;
  const pos = s.pos || [0, 0, 0], q = s.q || [1, 0, 0, 0];
  const toWorld = (pb) => add(pos, rot(q, add(m.base_position_frd_m, rot(m.q_frd_from_base, pb))));
  const out = { hips: [], knees: [], joints: [], plate: null };
  const th = s.theta_rad;
  LEG_A.forEach((a, i) => {
    const c = Math.cos(a), sn = Math.sin(a);
    out.hips.push(toWorld([g.R_m * c, g.R_m * sn, 0]));
    if (th) {
      const k = g.R_m + g.L_m * Math.cos(th[i]);
      out.knees.push(toWorld([k * c, k * sn, -g.L_m * Math.sin(th[i])]));
    }
    if (s.fk_b) out.joints.push(toWorld([s.fk_b[0] + g.r_m * c, s.fk_b[1] + g.r_m * sn, s.fk_b[2]]));
  });
  if (s.fk_b) out.plate = toWorld(s.fk_b);
  out.body = (v) => add(pos, rot(q, v));
  out.center = pos;
  return out;
}

function projector(canvas, center) {
  const cx = canvas.width / 2, cy = canvas.height * 0.3;
  return (p) => {
    const e = p[1] - center[1], n = p[0] - center[0], u = -(p[2] - center[2]);
    const x = e * D[1] - n * D[0];                                  // screen right: south-east
    const y = (e * D[0] + n * D[1]) * Math.sin(EL) + u * Math.cos(EL);
    return [cx + SCALE * x, cy - SCALE * y];
  };
}

function line(ctx, P, a, b, color, width) {
  const pa = P(a), pb = P(b);
  ctx.strokeStyle = color; ctx.lineWidth = width;
  ctx.beginPath(); ctx.moveTo(pa[0], pa[1]); ctx.lineTo(pb[0], pb[1]); ctx.stroke();
}

function poly(ctx, P, pts, color, fill) {
  ctx.beginPath();
  pts.forEach((p, i) => { const s = P(p); if (i) ctx.lineTo(s[0], s[1]); else ctx.moveTo(s[0], s[1]); });
  ctx.closePath();
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.stroke();
}

function ring(center, r, frame) {
  const pts = [];
  for (let k = 0; k < 24; k++) {
    const a = 2 * Math.PI * k / 24;
    pts.push(frame([center[0] + r * Math.cos(a), center[1] + r * Math.sin(a), center[2]]));
  }
  return pts;
}

function drawScene(s, sc) {
  const cv = document.getElementById("scene"), ctx = cv.getContext("2d");
  ctx.clearRect(0, 0, cv.width, cv.height);
  const P = projector(cv, sc.center);
  // ground grid (D = 0 plane would be far away: a 1 m grid 0.6 m below the body instead)
  ctx.globalAlpha = 0.35;
  const gz = sc.center[2] + 0.6;
  for (let k = -5; k <= 5; k++) {
    const o = sc.center, st = 0.1 * k;
    line(ctx, P, [o[0] + st, o[1] - 0.5, gz], [o[0] + st, o[1] + 0.5, gz], "#999", 1);
    line(ctx, P, [o[0] - 0.5, o[1] + st, gz], [o[0] + 0.5, o[1] + st, gz], "#999", 1);
  }
  ctx.globalAlpha = 1;
  // the drone: four rotor arms, rotor discs, forward axis
  for (const [x, y] of [[1, 1], [1, -1], [-1, 1], [-1, -1]]) {
    const tip = [0.16 * x, 0.16 * y, 0];
    line(ctx, P, sc.body([0, 0, 0]), sc.body(tip), "#777", 4);
    poly(ctx, P, ring(tip, 0.09, sc.body), "#aaa", "rgba(150,150,150,0.15)");
  }
  line(ctx, P, sc.body([0, 0, 0]), sc.body([0.2, 0, 0]), "#d33", 2);
  // the arm
  poly(ctx, P, sc.hips, "#222", "rgba(0,0,0,0.08)");
  sc.knees.forEach((k, i) => {
    line(ctx, P, sc.hips[i], k, "#2463c9", 5);
    if (sc.joints[i]) line(ctx, P, k, sc.joints[i], "#e08a1e", 3);
  });
  if (sc.joints.length === 3) poly(ctx, P, sc.joints, "#1a9c3a", "rgba(26,156,58,0.35)");
  // the world goal
  if (s.goal_w) {
    poly(ctx, P, ring(s.goal_w, 0.03, (v) => v), "#d22", null);
    line(ctx, P, add(s.goal_w, [0, 0, -0.03]), add(s.goal_w, [0, 0, 0.03]), "#d22", 1);
  }
}

function drawPlot(s) {
  const cv = document.getElementById("plot"), ctx = cv.getContext("2d");
  ctx.clearRect(0, 0, cv.width, cv.height);
  const rows = s.err || [], W = cv.width, H = cv.height, span = 10;
  let lim = 20;
  rows.forEach((r) => { for (let k = 1; k < 4; k++) lim = Math.max(lim, 1e3 * Math.abs(r[k])); });
  const X = (t) => W * (1 - (s.t - t) / span), Y = (mm) => H / 2 - (H / 2 - 8) * mm / lim;
  ctx.strokeStyle = "#ccc"; ctx.lineWidth = 1;
  ctx.beginPath(); ctx.moveTo(0, H / 2); ctx.lineTo(W, H / 2); ctx.stroke();
  ctx.fillStyle = "#666";
  ctx.fillText(`±${lim.toFixed(0)} mm`, 4, 12);
  ctx.fillText(`-${span} s`, 4, H - 4);
  ["#d33", "#2a2", "#33d"].forEach((c, k) => {
    ctx.strokeStyle = c; ctx.lineWidth = 1.5; ctx.beginPath();
    rows.forEach((r, i) => { const x = X(r[0]), y = Y(1e3 * r[k + 1]); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.stroke();
  });
}

function render(s) {
  frames += 1;
  const sc = scene(s);
  drawScene(s, sc);
  drawPlot(s);
  const deg = (th) => th.map((v) => (v * 180 / Math.PI).toFixed(1)).join(" ");
  document.getElementById("mode").textContent = s.mode || "–";
  document.getElementById("t").textContent = s.t === undefined ? "–" : s.t.toFixed(2);
  document.getElementById("joints").textContent = s.theta_rad ? deg(s.theta_rad) : "–";
  const last = (s.err || []).slice(-1)[0];
  document.getElementById("errnow").textContent = last
    ? (1e3 * Math.hypot(last[1], last[2], last[3])).toFixed(1) : "–";
  document.getElementById("drawn").textContent = JSON.stringify({
    seq: s.seq, t: s.t, frames, theta_rad: s.theta_rad, theta_source: s.theta_source,
    hips_ned_m: sc.hips, knees_ned_m: sc.knees, joints_ned_m: sc.joints, plate_ned_m: sc.plate,
    goal_ned_m: s.goal_w, err_rows: (s.err || []).length,
  });
}

async function poll() {
  try {
    const r = await fetch("state", { cache: "no-store" });
    const s = await r.json();
    if (s.t !== undefined) render(s);
    document.getElementById("conn").textContent = s.t === undefined ? "waiting for ticks" : "live";
  } catch (e) {
    document.getElementById("conn").textContent = "companion not reachable";
  }
  setTimeout(poll, 100);
}
poll();
