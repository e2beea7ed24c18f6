// Pallet map: floor plan (GET /api/v1/floorplan), pallets and AGV poses (GET /api/v1/pallets)
// with their 95 % ellipses; refreshed every 3 s.
"use strict";
FS.header("/map");
const K95 = Math.sqrt(5.991464547107979); // χ²(2 dof, 0.95) → k (thesis K = k²)
let plan = null;

function ellipse(x, y, C, n = 48) {
  // boundary {p : (p−m)ᵀ C⁻¹ (p−m) = k²} via the Cholesky factor of the 2×2 block
  const a = C[0][0], b = C[0][1], d = C[1][1];
  const l11 = Math.sqrt(Math.max(a, 1e-18)), l21 = b / l11;
  const l22 = Math.sqrt(Math.max(d - l21 * l21, 1e-18));
  const xs = [], ys = [];
  for (let i = 0; i <= n; i++) {
    const t = (2 * Math.PI * i) / n, c = K95 * Math.cos(t), s = K95 * Math.sin(t);
    xs.push(x + l11 * c);
    ys.push(y + l21 * c + l22 * s);
  }
  return [xs, ys];
}

function rect(x, y, th, depth, width) {
  // pallet footprint: face centre at (x, y), extending `depth` along θ
  const c = Math.cos(th), s = Math.sin(th), pts = [[0, -width / 2], [depth, -width / 2],
    [depth, width / 2], [0, width / 2], [0, -width / 2]];
  return [pts.map(p => x + c * p[0] - s * p[1]), pts.map(p => y + s * p[0] + c * p[1])];
}

function ageColor(age, maxAge) {
  const f = Math.min(1, Math.max(0, age / Math.max(maxAge, 1)));
  const a = [46, 125, 50], b = [176, 176, 176];
  const m = a.map((v, i) => Math.round(v + f * (b[i] - v)));
  return `rgb(${m[0]},${m[1]},${m[2]})`;
}

async function draw() {
  const zone = document.getElementById("zone").value;
  const [data, latest] = await Promise.all([
    FS.get("pallets" + (zone ? `?zone=${encodeURIComponent(zone)}` : "")),
    FS.get("identifications/latest")]);
  if (!data || !latest || !plan) return;
  const traces = [];
  for (const o of plan.objects) {
    traces.push({ x: o.polygon.map(p => p[0]), y: o.polygon.map(p => p[1]), type: "scatter",
      mode: "lines", fill: "toself", hoverinfo: "text", text: `${o.kind} ${o.id}`,
      line: { color: o.kind === "wall" ? "#455a64" : "#a1887f", width: 1 },
      fillcolor: o.kind === "wall" ? "#90a4ae" : "#d7ccc8", showlegend: false });
  }
  const maxAge = plan.pallet_max_age_s || 600;
  for (const p of data.pallets) {
    const prof = (plan.profiles || {})[p.profile] || { width: 0.8, depth: 1.2 };
    const [rx, ry] = rect(p.x, p.y, p.theta, prof.depth, prof.width);
    const col = ageColor(p.age_s, maxAge);
    traces.push({ x: rx, y: ry, type: "scatter", mode: "lines", fill: "toself", fillcolor: col,
      opacity: 0.45, line: { color: col, width: 1, dash: p.seen_by.length > 1 ? "solid" : "dash" },
      hoverinfo: "skip", showlegend: false });
    const [ex, ey] = ellipse(p.x, p.y, p.covariance);
    const sx = Math.sqrt(p.covariance[0][0]) * 100, sy = Math.sqrt(p.covariance[1][1]) * 100;
    const st = Math.sqrt(p.covariance[2][2]) * 180 / Math.PI;
    traces.push({ x: ex, y: ey, type: "scatter", mode: "lines", showlegend: false,
      line: { color: "#c62828", width: 2, dash: p.seen_by.length > 1 ? "solid" : "dash" },
      hoverinfo: "skip" });
    traces.push({ x: [p.x], y: [p.y], type: "scatter", mode: "markers", showlegend: false,
      marker: { color: col, size: 9, line: { color: "#1d2733", width: 1 } }, hoverinfo: "text",
      text: `pallet ${p.id} (${p.profile})<br>x ${p.x.toFixed(3)} m, y ${p.y.toFixed(3)} m, ` +
        `θ ${(p.theta * 180 / Math.PI).toFixed(1)}°<br>σ ${sx.toFixed(1)} cm × ${sy.toFixed(1)} cm,` +
        ` ${st.toFixed(2)}°<br>last seen ${FS.ago(p.age_s)} ago by ${p.last_agv}<br>` +
        `${p.observations} observations by ${p.seen_by.join(", ")}` + (p.zone ? `<br>zone ${p.zone}` : "") });
  }
  const unconf = latest.items.filter(c => !c.confirmed);
  for (const c of unconf) {
    const prof = (plan.profiles || {})[c.profile] || { width: 0.8, depth: 1.2 };
    const [rx, ry] = rect(c.x, c.y, c.theta, prof.depth, prof.width);
    traces.push({ x: rx, y: ry, type: "scatter", mode: "lines", showlegend: false,
      line: { color: "#ef6c00", width: 1.5, dash: "dot" }, hoverinfo: "text",
      text: `unconfirmed laser pallet (${c.agv}, ${FS.ago(c.age_s)} ago)<br>` +
        FS.esc(c.reason || (c.visible ? "no camera confirmation" : "not visible to the camera")) });
    const [ex, ey] = ellipse(c.x, c.y, c.covariance);
    traces.push({ x: ex, y: ey, type: "scatter", mode: "lines", showlegend: false,
      line: { color: "#ef6c00", width: 1, dash: "dot" }, hoverinfo: "skip" });
  }
  const agvs = Object.entries(data.agvs);
  for (const [name, a] of agvs) {
    const [x, y, th] = a.pose;
    const [ex, ey] = ellipse(x, y, a.covariance);
    traces.push({ x: ex, y: ey, type: "scatter", mode: "lines", line: { color: "#1565c0", width: 1 },
      hoverinfo: "skip", showlegend: false });
    traces.push({ x: [x, x + 0.8 * Math.cos(th)], y: [y, y + 0.8 * Math.sin(th)], type: "scatter",
      mode: "lines", line: { color: "#1565c0", width: 3 }, hoverinfo: "skip", showlegend: false });
    traces.push({ x: [x], y: [y], type: "scatter", mode: "markers+text", text: [name],
      textposition: "bottom center", showlegend: false, hoverinfo: "text",
      hovertext: `${name}<br>x ${x.toFixed(2)} m, y ${y.toFixed(2)} m, θ ${(th * 180 / Math.PI).toFixed(0)}°`,
      marker: { symbol: "triangle-right", size: 16, color: "#1565c0",
                angle: -th * 180 / Math.PI } });
  }
  // colour legend for the age scale
  traces.push({ x: [null], y: [null], type: "scatter", mode: "markers", showlegend: false,
    hoverinfo: "skip", marker: { colorscale: [[0, ageColor(0, 1)], [1, ageColor(1, 1)]], cmin: 0,
      cmax: maxAge / 60, color: [0], showscale: true,
      colorbar: { title: { text: "age [min]" }, thickness: 12, len: 0.6 } } });
  const b = plan.bounds;
  const annotations = [];
  if (!data.pallets.length) annotations.push({ text: "no confirmed pallets in the map yet " +
    `(${unconf.length} unconfirmed laser identifications shown dotted orange)`, showarrow: false,
    xref: "paper", yref: "paper", x: 0.5, y: 0.98, font: { size: 14, color: "#5d6b7a" } });
  if (!agvs.length) annotations.push({ text: "no AGV pose received yet (odometry)",
    showarrow: false, xref: "paper", yref: "paper", x: 0.5, y: 0.92,
    font: { size: 13, color: "#5d6b7a" } });
  Plotly.react("map", traces, FS.layout({
    xaxis: { range: [b[0], b[2]], title: "x [m]", zeroline: false, constrain: "domain" },
    yaxis: { range: [b[1], b[3]], title: "y [m]", scaleanchor: "x", scaleratio: 1, zeroline: false,
             constrain: "domain" },
    margin: { l: 50, r: 10, t: 10, b: 40 }, hovermode: "closest", annotations,
  }), FS.plotConfig);
  document.getElementById("summary").textContent =
    `${data.pallets.length} confirmed pallets · ${unconf.length} unconfirmed · ${agvs.length} AGVs · updated ${new Date().toLocaleTimeString()}`;
  document.body.dataset.loaded = "1";
}

FS.get("floorplan").then(p => {
  if (!p) return;
  plan = p;
  document.getElementById("source").textContent = "floor plan: " + p.source;
  const z = document.getElementById("zone");
  for (const name of Object.keys(p.zones || {})) z.insertAdjacentHTML("beforeend",
    `<option value="${FS.esc(name)}">${FS.esc(name)}</option>`);
  z.onchange = draw;
  draw();
  setInterval(draw, 3000);
});
