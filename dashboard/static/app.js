// Shared helpers of the forksight ops dashboard: API access, formatting for people, header.
"use strict";
const FS = (() => {
  const API = "/api/v1";

  // Percent with sensible decimals: 1 decimal, more (up to 4) only when 1 would round a value
  // that is not exactly 0 or 1 to "0.0"/"100.0" (P(safe) = 0.99996 is not 100 %).
  function pct(v) {
    if (v === null || v === undefined) return "—";
    if (v === 0) return "0 %";
    if (v === 1) return "100 %";
    for (let d = 1; d <= 4; d++) {
      const s = (100 * v).toFixed(d);
      if (Number(s) !== 100 && Number(s) !== 0) return s + " %";
    }
    return (v > 0.5 ? "> 99.9999" : "< 0.0001") + " %";
  }
  function ms(v) {
    if (v === null || v === undefined) return "—";
    return (v < 100 ? v.toFixed(1) : Math.round(v).toString()) + " ms";
  }
  function num(v, d = 2) {
    return v === null || v === undefined ? "—" : Number(v).toFixed(d);
  }
  function int(v) {
    return v === null || v === undefined ? "—" : Number(v).toLocaleString();
  }
  function time(ns) { return new Date(ns / 1e6).toLocaleTimeString(); }
  function datetime(ns) { return new Date(ns / 1e6).toLocaleString(); }
  function ago(seconds) {
    if (seconds === null || seconds === undefined) return "—";
    const s = Math.max(0, seconds);
    if (s < 90) return Math.round(s) + " s";
    if (s < 5400) return Math.round(s / 60) + " min";
    const h = Math.floor(s / 3600);
    return h + " h " + Math.round((s - 3600 * h) / 60) + " min";
  }
  function esc(s) {
    return String(s).replace(/[&<>"']/g, c => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;",
      '"': "&quot;", "'": "&#39;" }[c]));
  }

  const banner = () => document.getElementById("banner");
  function problem(msg) {
    const b = banner();
    if (!b) return;
    b.textContent = msg;
    b.classList.add("show");
  }
  function clearProblem() { const b = banner(); if (b) b.classList.remove("show"); }

  // GET JSON from the gateway; failures show in the banner (not as uncaught errors).
  async function get(path) {
    let r;
    try {
      r = await fetch(path.startsWith("/") ? path : API + "/" + path, { cache: "no-store" });
    } catch (e) {
      problem("gateway not reachable: " + e.message);
      return null;
    }
    if (!r.ok) {
      let detail = r.statusText;
      try { detail = (await r.json()).detail || detail; } catch (e) { /* not JSON */ }
      problem(`${path}: HTTP ${r.status} — ${detail}`);
      return null;
    }
    clearProblem();
    return r.json();
  }

  function header(active) {
    const links = [["/", "Fleet overview"], ["/live", "Live decisions"], ["/map", "Pallet map"],
                   ["/qualification", "Qualification"]];
    const h = document.createElement("header");
    h.innerHTML = `<span class="brand">forksight ops</span><nav>` +
      links.map(([u, t]) => `<a href="${u}" class="${u === active ? "active" : ""}">${t}</a>`)
        .join("") + `</nav><span class="status" id="hdr-status"></span>`;
    document.body.prepend(h);
    const b = document.createElement("div");
    b.id = "banner";
    b.className = "banner";
    h.after(b);
    get("/healthz").then(s => {
      if (!s) return;
      document.getElementById("hdr-status").textContent =
        `gateway ${s.status} · bus ${s.bus ? "connected" : "offline"} · up ${ago(s.uptime_s)}`;
    });
  }

  // Plotly defaults shared by every chart: no mode bar clutter, responsive, local times.
  const plotConfig = { displaylogo: false, responsive: true,
                       modeBarButtonsToRemove: ["select2d", "lasso2d"] };
  function layout(extra) {
    return Object.assign({
      margin: { l: 52, r: 14, t: 30, b: 38 }, font: { family: "system-ui, sans-serif", size: 12 },
      paper_bgcolor: "rgba(0,0,0,0)", plot_bgcolor: "#fff",
      legend: { orientation: "h", y: -0.22 },
    }, extra || {});
  }

  return { API, pct, ms, num, int, time, datetime, ago, esc, get, header, problem,
           clearProblem, plotConfig, layout };
})();
