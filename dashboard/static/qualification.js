// Qualification: the latest campaign results in docs/qualification/*.json, shown as tables.
// Identification counts are laid out as the thesis's Appendix A tables (requests, theoretical,
// true, false, null, none and the four ratios); other results are tabulated generically.
"use strict";
FS.header("/qualification");
const APPX = ["requests", "theoretical", "true", "false", "null", "none",
  "identification_ratio", "false_detection_ratio", "unsuccessful_elaboration", "efficiency"];
const RATIO = /(ratio|rate|efficiency|elaboration|share|fraction|coverage)/i;

function isScalar(v) { return v === null || ["number", "string", "boolean"].includes(typeof v); }
function fmt(k, v) {
  if (v === null || v === undefined) return "—";
  if (typeof v === "number") {
    if (RATIO.test(k) && v >= 0 && v <= 1) return FS.pct(v);
    if (Number.isInteger(v)) return v.toLocaleString();
    return Math.abs(v) >= 1000 || Math.abs(v) < 1e-3 ? v.toExponential(3) : v.toPrecision(4);
  }
  if (typeof v === "boolean") return v ? "yes" : "no";
  return FS.esc(String(v));
}
const isAppx = o => o && typeof o === "object" && !Array.isArray(o) && "requests" in o &&
  ("true" in o || "identification_ratio" in o);

function collectAppx(o, path, rows) {
  if (isAppx(o)) { rows.push([path.join(" / ") || "all", o]); return; }
  if (o && typeof o === "object") {
    for (const [k, v] of Object.entries(o)) collectAppx(v, [...path, k], rows);
  }
}

function table(cols, rows, keyName) {
  return `<table><thead><tr>${keyName ? `<th>${FS.esc(keyName)}</th>` : ""}` +
    cols.map(c => `<th class="num">${FS.esc(c.replaceAll("_", " "))}</th>`).join("") +
    `</tr></thead><tbody>` + rows.map(([k, r]) => `<tr>${keyName ? `<td>${FS.esc(k)}</td>` : ""}` +
      cols.map(c => `<td class="num">${fmt(c, r[c])}</td>`).join("") + `</tr>`).join("") +
    `</tbody></table>`;
}

function generic(o, depth, name) {
  if (isScalar(o)) return `<p>${fmt(name || "", o)}</p>`;
  if (Array.isArray(o)) {
    if (o.length && o.every(r => r && typeof r === "object" && !Array.isArray(r) &&
        Object.values(r).every(isScalar))) {
      const cols = [...new Set(o.flatMap(r => Object.keys(r)))];
      const shown = o.slice(0, 60);
      return table(cols, shown.map((r, i) => [String(i + 1), r]), "#") +
        (o.length > shown.length ? `<p class="small muted">${o.length - shown.length} more rows not shown</p>` : "");
    }
    if (o.every(isScalar)) {
      return `<p class="small">${o.slice(0, 40).map(v => fmt(name || "", v)).join(", ")}` +
        `${o.length > 40 ? ` … (${o.length} values)` : ""}</p>`;
    }
    return o.slice(0, 10).map((v, i) => generic(v, depth + 1, `${name} ${i + 1}`)).join("");
  }
  const ent = Object.entries(o).filter(([k]) => !k.startsWith("_"));
  const scal = ent.filter(([, v]) => isScalar(v));
  const nested = ent.filter(([, v]) => !isScalar(v));
  let html = "";
  // a dict of flat dicts with shared keys → one table
  const flat = nested.filter(([, v]) => v && !Array.isArray(v) && Object.values(v).every(isScalar));
  if (flat.length >= 2 && flat.length === nested.length) {
    const cols = [...new Set(flat.flatMap(([, v]) => Object.keys(v)))];
    html += table(cols, flat, "");
  } else {
    for (const [k, v] of nested) {
      if (depth < 4) html += `<h${Math.min(6, depth + 3)} style="margin:0.6rem 0 0.3rem">` +
        `${FS.esc(k.replaceAll("_", " "))}</h${Math.min(6, depth + 3)}>` + generic(v, depth + 1, k);
    }
  }
  if (scal.length) {
    html = `<dl class="kv">` + scal.map(([k, v]) => `<dt>${FS.esc(k.replaceAll("_", " "))}</dt>` +
      `<dd>${fmt(k, v)}</dd>`).join("") + `</dl>` + html;
  }
  return html;
}

FS.get("qualification").then(q => {
  if (!q) return;
  document.getElementById("dir").textContent = q.dir;
  const box = document.getElementById("files");
  if (!q.files.length) {
    box.innerHTML = `<div class="panel empty">no qualification results yet: run the ` +
      `campaigns (<code>forksight qualify …</code>) to write ${FS.esc(q.dir)}/*.json</div>`;
  }
  for (const f of q.files) {
    const sec = document.createElement("section");
    sec.className = "panel";
    sec.dataset.file = f.name;
    if (f.error) {
      sec.innerHTML = `<h2>${FS.esc(f.name)}</h2><p class="empty">${FS.esc(f.error)}</p>`;
    } else {
      const rows = [];
      collectAppx(f.data, [], rows);
      sec.innerHTML = `<h2>${FS.esc(f.name)} <span class="muted small">updated ` +
        `${new Date(f.mtime * 1000).toLocaleString()}</span></h2>` +
        (rows.length ? `<h3 style="margin:0.3rem 0">Identification (Appendix A layout)</h3>` +
          table(APPX, rows.map(([k, r]) => [k, { theoretical: (r.true ?? 0) + (r.false ?? 0) +
            (r.null ?? 0), ...r }]), "campaign") : "") +
        `<details${rows.length ? "" : " open"}><summary class="small muted">all results</summary>` +
        generic(f.data, 0, f.name) + `</details>`;
    }
    box.appendChild(sec);
  }
  document.body.dataset.loaded = "1";
});
