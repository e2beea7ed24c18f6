// Live decisions: Server-Sent Events from GET /api/v1/stream/decisions, filtered here and
// server-side (AGV, decision), newest first, each row linking to the decision detail.
"use strict";
FS.header("/live");
const MAX_ROWS = 500;
const q = new URLSearchParams(location.search);
const fAgv = document.getElementById("f-agv");
const fDec = document.getElementById("f-decision");
const fText = document.getElementById("f-text");
const body = document.querySelector("#feed tbody");
const state = document.getElementById("feed-state");
let es = null;
const agvs = new Set();

function flags(f) {
  return `<span class="flags">` + ["pallet", "confirmed", "visible", "forkable"].map(k =>
    `<span class="${f[k] ? "y" : "n"}" title="${k}: ${f[k] ? "yes" : "no"}">${k}</span>`).join("") +
    `</span>`;
}

function addAgv(a) {
  if (agvs.has(a)) return;
  agvs.add(a);
  const cur = fAgv.value;
  fAgv.innerHTML = `<option value="">all</option>` + [...agvs].sort().map(x =>
    `<option value="${FS.esc(x)}">${FS.esc(x)}</option>`).join("");
  fAgv.value = cur;
}

function textOk(tr) {
  const t = fText.value.trim().toLowerCase();
  return !t || tr.dataset.reasons.toLowerCase().includes(t);
}

function row(d, fresh) {
  addAgv(d.agv);
  const tr = document.createElement("tr");
  tr.dataset.id = d.id;
  tr.dataset.reasons = d.reasons.join(" ");
  if (fresh) tr.className = "new";
  tr.innerHTML = `<td title="${FS.datetime(d.t_ns)}">${FS.time(d.t_ns)}</td>` +
    `<td>${FS.esc(d.agv)}</td><td><span class="badge ${d.decision}">${d.decision}</span></td>` +
    `<td class="num">${d.p_safe === null ? "—" : FS.pct(d.p_safe)}</td><td>${flags(d.flags)}</td>` +
    `<td class="small">${d.reasons.map(FS.esc).join("<br>")}</td>` +
    `<td class="num">${FS.ms(d.latency_ms)}</td>` +
    `<td><a href="/decisions/${encodeURIComponent(d.id)}">detail →</a></td>`;
  tr.style.display = textOk(tr) ? "" : "none";
  const ph = body.querySelector(".placeholder");
  if (ph) ph.remove();
  body.prepend(tr);
  while (body.children.length > MAX_ROWS) body.lastElementChild.remove();
}

function connect() {
  if (es) es.close();
  body.innerHTML = `<tr class="placeholder"><td colspan="8" class="empty">no decisions ` +
    `match yet — waiting for pick requests</td></tr>`;
  const p = new URLSearchParams({ backlog: "50" });
  if (fAgv.value) p.set("agv", fAgv.value);
  if (fDec.value) p.set("decision", fDec.value);
  const qs = new URLSearchParams();
  if (fAgv.value) qs.set("agv", fAgv.value);
  if (fDec.value) qs.set("decision", fDec.value);
  history.replaceState(null, "", qs.toString() ? "?" + qs : location.pathname);
  es = new EventSource(`${FS.API}/stream/decisions?${p}`);
  state.textContent = "connecting…";
  state.dataset.state = "connecting";
  es.addEventListener("hello", () => {
    state.textContent = "● live";
    state.style.color = "var(--ok)";
    state.dataset.state = "live";
    document.body.dataset.loaded = "1";
  });
  es.addEventListener("decision", ev => row(JSON.parse(ev.data), true));
  es.onerror = () => {
    state.textContent = "reconnecting…";
    state.style.color = "var(--bad)";
    state.dataset.state = "reconnecting";
  };
}

FS.get("services").then(s => { if (s) Object.keys(s.agvs).forEach(addAgv); })
  .then(() => {
    if (q.get("agv")) { addAgv(q.get("agv")); fAgv.value = q.get("agv"); }
    if (q.get("decision")) fDec.value = q.get("decision");
    connect();
  });
fAgv.onchange = connect;
fDec.onchange = connect;
fText.oninput = () => body.querySelectorAll("tr[data-id]").forEach(tr => {
  tr.style.display = textOk(tr) ? "" : "none";
});
