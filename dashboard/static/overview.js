// Fleet overview: KPIs (GET /api/v1/kpis), time series, liveliness and alerts.
"use strict";
FS.header("/");
const WINDOWS = [["1h", "last hour"], ["8h", "shift (8 h)"], ["24h", "day"], ["7d", "week"],
                 ["all", "all"]];
const params = new URLSearchParams(location.search);
let windowSel = params.get("window") || "1h";

const verified = k => k.true_identifications + k.false_identifications;
// a ratio over verified identifications is empty until an outcome says true or false
const noVerified = k => (!k.requests ? "no pick requests yet" : !k.identifications
  ? "no identifications yet" : "no picked / impact outcomes reported yet");
// [key, label, value(k), format, empty-state text when the value is null, detail(k)]
const KPIS = [
  ["identification_ratio", "Identification ratio", k => k.identification_ratio, FS.pct,
    noVerified, k => `${k.true_identifications} true of ${verified(k)} verified`],
  ["false_detection_ratio", "False-detection ratio", k => k.false_detection_ratio, FS.pct,
    noVerified, k => `${k.false_identifications} false of ${verified(k)} verified`],
  ["unsuccessful_elaboration", "Unsuccessful elaboration", k => k.unsuccessful_elaboration,
    FS.pct, noVerified, k => `${k.no_identifications} without pallet / ${verified(k)} verified`],
  ["efficiency", "Efficiency", k => k.efficiency, FS.pct, () => "no pick requests yet",
    k => `${k.true_identifications} true of ${k.requests} requests`],
  ["pick_success_rate", "Pick success", k => k.pick_success_rate, FS.pct,
    () => "no pick outcomes reported yet", k => `${k.outcomes.picked} of ${k.picks_with_outcome} picks`],
  ["impact_rate", "Impact rate", k => k.impact_rate, FS.pct,
    () => "no pick outcomes reported yet", k => `${k.outcomes.impact} of ${k.picks_with_outcome} picks`],
  ["latency_p50", "Decision latency p50", k => k.latency_ms.p50, FS.ms, () => "no decisions yet",
    k => `${k.latency_ms.n} decisions`],
  ["latency_p99", "Decision latency p99", k => k.latency_ms.p99, FS.ms, () => "no decisions yet",
    k => `p95 ${FS.ms(k.latency_ms.p95)}`],
  ["requests", "Pick requests", k => k.requests, FS.int, () => "",
    k => Object.entries(k.decisions).filter(([, n]) => n).map(([d, n]) => `${n} ${d}`).join(" · ")],
];
const ALERT_KEY = { latency_p99: "latency_p99_ms" };

function windowButtons() {
  document.getElementById("windows").innerHTML = WINDOWS.map(([w, t]) =>
    `<button data-window="${w}" class="${w === windowSel ? "on" : ""}">${t}</button>`).join(" ");
  document.querySelectorAll("#windows button").forEach(b => b.onclick = () => {
    windowSel = b.dataset.window;
    history.replaceState(null, "", "?window=" + windowSel);
    windowButtons();
    refresh();
  });
}

function cell(scope, key, k, fmt, empty) {
  const v = KPIS.find(x => x[0] === key)[2](k);
  const txt = v === null || v === undefined ? "—" : fmt(v);
  const title = v === null || v === undefined ? empty(k) : "";
  return { v, txt, title, attrs: `data-scope="${FS.esc(scope)}" data-kpi="${key}" ` +
    `data-raw='${JSON.stringify(v === undefined ? null : v)}'` };
}

function alertSet(alerts) {
  const s = new Set();
  for (const a of alerts) if (a.kpi) s.add(a.scope + "/" + a.kpi);
  return s;
}

function renderCards(k, alerted) {
  document.getElementById("fleet-cards").innerHTML = KPIS.map(([key, label, , fmt, empty, det]) => {
    const c = cell("fleet", key, k, fmt, empty);
    const bad = alerted.has("fleet/" + (ALERT_KEY[key] || key));
    const sub = c.v === null || c.v === undefined ? empty(k) : det(k);
    return `<div class="card${bad ? " alert" : ""}"><div class="label">${label}</div>` +
      `<div class="value" ${c.attrs}>${c.txt}</div><div class="sub">${FS.esc(sub)}</div></div>`;
  }).join("");
}

function svcDots(agv, services, expected) {
  const sv = services[agv] || {};
  const names = [...new Set([...expected, ...Object.keys(sv)])];
  return names.map(s => {
    const st = sv[s];
    const cls = !st ? "never" : st.alive ? "up" : "down";
    const tip = !st ? "never seen" : (st.alive ? "alive since " : "down since ") +
      new Date(st.changed * 1000).toLocaleTimeString();
    return `<span class="svc" title="${tip}" data-agv="${FS.esc(agv)}" data-service="${s}" ` +
      `data-state="${cls}"><span class="dot ${cls}"></span>${s}</span>`;
  }).join("");
}

function renderTable(kp, services, expected, alerted) {
  const t = document.getElementById("agv-table");
  const cols = KPIS.filter(x => x[0] !== "requests");
  t.querySelector("thead").innerHTML = "<tr><th>AGV</th><th class='num'>requests</th>" +
    cols.map(c => `<th class="num">${c[1]}</th>`).join("") + "<th>services</th></tr>";
  const agvs = [...new Set([...Object.keys(kp.agvs), ...Object.keys(services)])].sort();
  const row = (scope, k, cls) => {
    const cells = cols.map(([key, , , fmt, empty]) => {
      const c = cell(scope, key, k, fmt, empty);
      const bad = alerted.has(scope + "/" + (ALERT_KEY[key] || key));
      return `<td class="num" ${c.attrs} title="${FS.esc(c.title)}"` +
        `${bad ? ' style="color:var(--bad);font-weight:700"' : ""}>${c.txt}</td>`;
    }).join("");
    const name = scope === "fleet" ? "fleet" : FS.esc(scope);
    const svc = scope === "fleet" ? "" : svcDots(scope, services, expected);
    const req = `<td class="num" data-scope="${FS.esc(scope)}" data-kpi="requests" ` +
      `data-raw='${k ? k.requests : 0}'>${k ? FS.int(k.requests) : "0"}</td>`;
    return `<tr class="${cls}"><td>${name}</td>${req}${cells}<td>${svc}</td></tr>`;
  };
  const empty = { requests: 0, identifications: 0, true_identifications: 0,
    false_identifications: 0, no_identifications: 0, identification_ratio: null,
    false_detection_ratio: null, unsuccessful_elaboration: null, efficiency: null,
    pick_success_rate: null, impact_rate: null, picks_with_outcome: 0,
    outcomes: { picked: 0, impact: 0 }, decisions: {},
    latency_ms: { p50: null, p95: null, p99: null, n: 0 } };
  let html = row("fleet", kp.fleet, "fleet");
  for (const a of agvs) html += row(a, kp.agvs[a] || empty, "");
  if (!agvs.length) {
    html += `<tr><td colspan="${cols.length + 3}" class="empty">no AGV has reported yet ` +
      `(no pick requests in this window and no live services)</td></tr>`;
  }
  t.querySelector("tbody").innerHTML = html;
  const sel = document.getElementById("chart-agv");
  const cur = sel.value;
  sel.innerHTML = `<option value="">whole fleet</option>` +
    agvs.map(a => `<option value="${FS.esc(a)}">${FS.esc(a)}</option>`).join("");
  sel.value = agvs.includes(cur) ? cur : "";
}

function renderAlerts(al) {
  const ul = document.getElementById("alerts");
  const label = k => KPIS.find(x => (ALERT_KEY[x[0]] || x[0]) === k)?.[1] || k;
  const fmtv = (k, v) => (k.endsWith("_ms") ? FS.ms(v) : FS.pct(v));
  if (!al.alerts.length) {
    ul.innerHTML = `<li class="none">no alerts: every KPI with enough samples is within its ` +
      `limit and every service seen is alive</li>`;
  } else {
    ul.innerHTML = al.alerts.map(a => a.kpi
      ? `<li class="${a.level}" data-alert="${a.kpi}">${FS.esc(a.scope)}: ${label(a.kpi)} ` +
        `${fmtv(a.kpi, a.value)} ${a.op} limit ${fmtv(a.kpi, a.limit)} (${a.samples} samples)</li>`
      : a.since === null
        ? `<li class="warning" data-alert="service">${FS.esc(a.scope)}: service ` +
          `<b>${FS.esc(a.service)}</b> has never come up (no liveliness token seen)</li>`
        : `<li class="error" data-alert="service">${FS.esc(a.scope)}: service ` +
          `<b>${FS.esc(a.service)}</b> is down since ${new Date(a.since * 1000).toLocaleTimeString()}</li>`
    ).join("");
  }
  document.getElementById("alert-rules").textContent = "limits: " +
    Object.entries(al.rules).map(([k, r]) => `${label(k)} ` +
      ("min" in r ? "≥ " + fmtv(k, r.min) : "≤ " + fmtv(k, r.max))).join(" · ");
}

function renderCharts(ts) {
  const x = ts.t.map(t => new Date(1000 * (t + ts.bucket_s / 2)));
  const s = ts.series;
  const p = v => v.map(y => (y === null ? null : 100 * y));
  const line = (name, y, color) => ({ x, y: p(y), name, mode: "lines+markers", type: "scatter",
    line: { color }, connectgaps: false, hovertemplate: "%{y:.1f} %<extra>" + name + "</extra>" });
  const anyData = s.requests.some(n => n > 0);
  const note = anyData ? [] : [{ text: "no pick requests in this window", showarrow: false,
    xref: "paper", yref: "paper", x: 0.5, y: 0.5, font: { size: 14, color: "#5d6b7a" } }];
  Plotly.react("chart-ratios", [
    line("identification ratio", s.identification_ratio, "#1565c0"),
    line("false detection", s.false_detection_ratio, "#c62828"),
    line("efficiency", s.efficiency, "#2e7d32"),
    line("pick success", s.pick_success_rate, "#6a1b9a"),
  ], FS.layout({ yaxis: { title: "%", range: [0, 105] }, annotations: note,
                 title: { text: `per ${FS.ago(ts.bucket_s)} bucket`, font: { size: 12 } } }),
  FS.plotConfig);
  const colors = { PICK: "#2e7d32", APPROACH: "#1565c0", REJECT: "#c62828", NO_PALLET: "#8a8a8a" };
  const bars = Object.keys(colors).map(d => ({ x, y: s["decisions_" + d], name: d, type: "bar",
    marker: { color: colors[d] } }));
  bars.push({ x, y: s.latency_p99_ms, name: "latency p99", yaxis: "y2", mode: "lines+markers",
    type: "scatter", line: { color: "#f2a900" }, hovertemplate: "%{y:.1f} ms<extra>p99</extra>" });
  Plotly.react("chart-decisions", bars, FS.layout({ barmode: "stack", annotations: note,
    yaxis: { title: "decisions" },
    yaxis2: { title: "ms", overlaying: "y", side: "right", rangemode: "tozero" },
    margin: { l: 52, r: 48, t: 30, b: 38 } }), FS.plotConfig);
}

async function refresh() {
  const agv = document.getElementById("chart-agv").value;
  const [kp, sv, al, ts] = await Promise.all([
    FS.get(`kpis?window=${windowSel}`), FS.get("services"), FS.get(`alerts?window=${windowSel}`),
    FS.get(`kpis/timeseries?window=${windowSel}&buckets=24` + (agv ? `&agv=${agv}` : "")),
  ]);
  if (!kp || !sv || !al || !ts) return;
  const alerted = alertSet(al.alerts);
  renderCards(kp.fleet, alerted);
  renderTable(kp, sv.agvs, sv.expected, alerted);
  renderAlerts(al);
  renderCharts(ts);
  document.getElementById("definitions-text").textContent = kp.definitions;
  document.getElementById("updated").textContent = "updated " + new Date().toLocaleTimeString();
  document.body.dataset.loaded = "1";
}

windowButtons();
document.getElementById("chart-agv").onchange = refresh;
refresh();
setInterval(refresh, 5000);
