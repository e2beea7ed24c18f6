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

// Minimal Markdown for the generated campaign reports: headings, pipe tables, lists and
// paragraphs; inline code, bold and link text. Everything is HTML-escaped first.
function inline(t) {
  return FS.esc(t).replace(/`([^`]+)`/g, "<code>$1</code>")
    .replace(/\*\*([^*]+)\*\*/g, "<b>$1</b>").replace(/(^|[\s(])\*([^*\s][^*]*)\*/g, "$1<i>$2</i>")
    .replace(/\\([*_|\\])/g, "$1").replace(/\[([^\]]+)\]\([^)]+\)/g, "$1");
}
function markdown(text) {
  const lines = text.split("\n");
  let html = "", i = 0;
  const cells = l => l.trim().replace(/\\\|/g, "\u0000").replace(/^\|/, "").replace(/\|$/, "")
    .split("|").map(c => c.trim().replace(/\u0000/g, "|"));
  while (i < lines.length) {
    const l = lines[i];
    if (/^#{1,6} /.test(l)) {
      const n = Math.min(6, l.match(/^#+/)[0].length + 1);
      html += `<h${n} style="margin:0.7rem 0 0.3rem">${inline(l.replace(/^#+ /, ""))}</h${n}>`;
      i++;
    } else if (l.trim().startsWith("|") && i + 1 < lines.length && /^\s*\|?[\s:|-]+\|?\s*$/.test(lines[i + 1])) {
      const head = cells(l);
      i += 2;
      const rows = [];
      while (i < lines.length && lines[i].trim().startsWith("|")) rows.push(cells(lines[i++]));
      const num = c => /^[-+−]?[\d.,]+\s*(%|ms|s|m|cm|°|px)?$/.test(c);
      html += `<table class="md"><thead><tr>${head.map(h => `<th>${inline(h)}</th>`).join("")}` +
        `</tr></thead><tbody>${rows.map(r => `<tr>${r.map(c => `<td class="${num(c) ? "num" : ""}">` +
        `${inline(c)}</td>`).join("")}</tr>`).join("")}</tbody></table>`;
    } else if (/^\s*([-*]|\d+\.) /.test(l)) {
      const tag = /^\s*\d+\. /.test(l) ? "ol" : "ul";
      const bullet = tag === "ol" ? /^\s*\d+\. / : /^\s*[-*] /;
      html += `<${tag}>`;
      while (i < lines.length && bullet.test(lines[i])) {
        let item = lines[i++].replace(bullet, "");
        while (i < lines.length && /^\s{2,}\S/.test(lines[i]) && !bullet.test(lines[i])) {
          item += " " + lines[i++].trim();
        }
        html += `<li>${inline(item)}</li>`;
      }
      html += `</${tag}>`;
    } else if (l.trim().startsWith("```")) {
      let code = "";
      i++;
      while (i < lines.length && !lines[i].trim().startsWith("```")) code += lines[i++] + "\n";
      i++;
      html += `<pre>${FS.esc(code)}</pre>`;
    } else if (l.trim()) {
      let para = l;
      i++;
      while (i < lines.length && lines[i].trim() && !/^(#|\||[-*] |\d+\. |```)/.test(lines[i].trim())) {
        para += " " + lines[i++];
      }
      html += `<p>${inline(para)}</p>`;
    } else {
      i++;
    }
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
  if (q.files.length) {
    box.insertAdjacentHTML("beforeend", `<nav class="panel small toc">` + q.files.map(f =>
      `<a href="#q-${encodeURIComponent(f.name)}" style="margin-right:1rem">${FS.esc(f.name)}</a>`)
      .join("") + `</nav>`);
  }
  for (const f of q.files) {
    const sec = document.createElement("section");
    sec.className = "panel";
    sec.id = "q-" + encodeURIComponent(f.name);
    sec.dataset.file = f.name;
    if (f.markdown !== undefined) {
      sec.innerHTML = `<h2>${FS.esc(f.name)} <span class="muted small">updated ` +
        `${new Date(f.mtime * 1000).toLocaleString()}</span></h2>` + markdown(f.markdown);
    } else if (f.error) {
      sec.innerHTML = `<h2>${FS.esc(f.name)}</h2><p class="empty">${FS.esc(f.error)}</p>`;
    } else {
      const rows = [];
      collectAppx(f.data, [], rows);
      sec.innerHTML = `<h2>${FS.esc(f.name)} <span class="muted small">updated ` +
        `${new Date(f.mtime * 1000).toLocaleString()}</span></h2>` +
        (rows.length ? `<h3 style="margin:0.3rem 0">Identification (Appendix A layout)</h3>` +
          table(APPX, rows.map(([k, r]) => [k, { theoretical: (r.true ?? 0) + (r.false ?? 0) +
            (r.null ?? 0), ...r }]), "campaign") : "") +
        `<details><summary class="small muted">all results (${FS.esc(f.name)})</summary>` +
        generic(f.data, 0, f.name) + `</details>`;
    }
    box.appendChild(sec);
  }
  document.body.dataset.loaded = "1";
});
