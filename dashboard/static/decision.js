// Decision detail: what was decided and why, its inputs/outcomes, and the thesis pictures
// rendered by the gateway (GET /api/v1/decisions/{id}/pictures[/{name}.png]).
"use strict";
FS.header("");
const id = decodeURIComponent(location.pathname.split("/").pop());

function kv(el, rows) {
  el.innerHTML = rows.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("");
}

async function load() {
  document.getElementById("json-link").href = `${FS.API}/decisions/${encodeURIComponent(id)}`;
  const det = await FS.get(`decisions/${encodeURIComponent(id)}`);
  if (!det) {
    document.getElementById("title").textContent = "Decision not found";
    return;
  }
  const d = det.decision;
  document.getElementById("title").innerHTML =
    `Decision <span class="badge ${d.decision}">${d.decision}</span> ` +
    `<span class="muted small">${FS.esc(d.agv)} · ${FS.datetime(
      d.timestamp.sec * 1e9 + d.timestamp.nsec)}</span>`;
  const fl = d.flags;
  const ref = d.reference_pose;
  kv(document.getElementById("summary"), [
    ["P(safe)", d.p_safe === null ? "— (not computed)" : FS.pct(d.p_safe) +
      ` <span class="muted small">(${d.p_safe.toFixed(5)})</span>`],
    ["flags", ["pallet", "confirmed", "visible", "forkable"].map(k =>
      `<span class="${fl[k] ? "" : "muted"}">${fl[k] ? "✔" : "✘"} ${k}</span>`).join(" &nbsp;")],
    ["reasons", d.reasons.map(FS.esc).join("<br>") || "—"],
    ["reference pose", ref ? `x ${ref[0].toFixed(3)} m, y ${ref[1].toFixed(3)} m, ` +
      `θ ${(ref[2] * 180 / Math.PI).toFixed(2)}° (vehicle frame)` : "—"],
    ["decision latency", FS.ms(d.latency_ms)],
    ["configuration", FS.esc(d.config_version || "—")],
  ]);
  const outs = det.outcomes.length ? det.outcomes.map(o => `<b>${FS.esc(o.result)}</b> ` +
    `(${o.action_status}) ${FS.time(o.timestamp.sec * 1e9 + o.timestamp.nsec)}` +
    (o.detail ? ` — <span class="small">${FS.esc(o.detail)}</span>` : "")).join("<br>")
    : `<span class="empty">no outcome reported yet</span>`;
  kv(document.getElementById("inputs"), [
    ["outcome", outs],
    ["stored inputs", Object.keys(det.inputs).sort().join(", ") || "none (decision came from the bus only)"],
    ["input refs", d.inputs.map(r => `${FS.esc(r.kind)} <span class="muted small">` +
      `${FS.esc(r.id.slice(0, 12))}</span>`).join("<br>")],
    ["logged via", FS.esc(det.source)],
    ["request id", `<span class="small">${FS.esc(d.request_id)}</span>`],
  ]);
  const idx = await FS.get(`decisions/${encodeURIComponent(id)}/pictures`);
  if (!idx) return;
  const box = document.getElementById("pictures");
  box.innerHTML = idx.pictures.map(p => `<figure data-picture="${p.name}">` +
    `<figcaption>${FS.esc(p.title)}${p.name === "camera" && !idx.image_kept && p.available
      ? " — <b>no camera image was kept for this decision</b>" : ""}</figcaption>` +
    (p.available ? `<img alt="${FS.esc(p.title)}" src="${p.url}" loading="eager">`
      : `<div class="missing empty">${FS.esc(p.missing)}</div>`) + `</figure>`).join("");
  let pending = idx.pictures.filter(p => p.available).length;
  const done = () => { if (--pending <= 0) document.body.dataset.loaded = "1"; };
  if (!pending) document.body.dataset.loaded = "1";
  box.querySelectorAll("img").forEach(img => {
    img.onload = done;
    img.onerror = () => {
      img.replaceWith(Object.assign(document.createElement("div"),
        { className: "missing empty", textContent: "the gateway could not draw this picture" }));
      done();
    };
  });
}
load();
