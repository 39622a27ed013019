// The job list, the upload form and the per-mission history; polls the JSON API.
"use strict";

const $ = (s) => document.querySelector(s);
const tokenBox = $("#token");
tokenBox.value = localStorage.getItem("sailverify_token") || "";
function saveToken() {
  localStorage.setItem("sailverify_token", tokenBox.value);
  // Reads of a private server (report pages opened in a tab) carry it as a cookie.
  document.cookie = "sailverify_token=" + encodeURIComponent(tokenBox.value) +
    "; path=/; SameSite=Strict";
}
tokenBox.addEventListener("change", saveToken);
saveToken();

function headers() {
  return tokenBox.value ? { Authorization: "Bearer " + tokenBox.value } : {};
}

function text(tag, value, cls) {
  const e = document.createElement(tag);
  e.textContent = value;
  if (cls) e.className = cls;
  return e;
}

function pct(x) { return x == null ? "" : (100 * x).toFixed(1) + " %"; }

async function loadShipped() {
  const r = await fetch("/api/shipped", { headers: headers() });
  if (!r.ok) return;
  for (const name of (await r.json()).shipped) {
    const o = document.createElement("option");
    o.value = o.textContent = name;
    $("#shipped").appendChild(o);
  }
}

$("#shipped").addEventListener("change", () => {
  $("#files-set").disabled = $("#shipped").value !== "";
});

$("#upload").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const form = new FormData(ev.target);
  for (const [k, v] of [...form.entries()]) {
    if (v === "" || (v instanceof File && v.name === "" && v.size === 0)) form.delete(k);
  }
  const msg = $("#message");
  msg.className = "";
  msg.textContent = "submitting...";
  const r = await fetch("/api/jobs", { method: "POST", body: form, headers: headers() });
  const body = await r.json();
  if (r.status === 201) {
    msg.textContent = "queued job " + body.id;
    refresh();
  } else {
    msg.className = "error";
    msg.textContent = body.error || ("HTTP " + r.status);
  }
});

async function cancel(id) {
  const r = await fetch("/api/jobs/" + id, { method: "DELETE", headers: headers() });
  if (!r.ok) $("#message").textContent = (await r.json()).error;
  refresh();
}

function row(job) {
  const tr = document.createElement("tr");
  tr.id = "job-" + job.id;
  tr.dataset.status = job.status;
  tr.appendChild(text("td", job.id.slice(0, 8)));
  tr.appendChild(text("td", job.mission));
  tr.appendChild(text("td", job.status, "status status-" + job.status));
  const p = job.progress;
  const prog = document.createElement("td");
  const bar = document.createElement("span");
  bar.className = "bar";
  const fill = document.createElement("span");
  fill.style.width = (p.total ? (100 * p.done) / p.total : 0) + "%";
  bar.appendChild(fill);
  prog.appendChild(bar);
  prog.appendChild(document.createTextNode(p.done + " / " + p.total));
  tr.appendChild(prog);
  tr.appendChild(text("td", p.rate_boat_steps_per_s ?
    (p.rate_boat_steps_per_s / 1e6).toFixed(2) + " M/s" : "", "num"));
  tr.appendChild(text("td", job.status === "running" && p.eta_s != null ?
    Math.round(p.eta_s) + " s" : "", "num"));
  const s = job.summary;
  tr.appendChild(text("td", s ? pct(s.outcomes.reached.rate) : "", "num"));
  tr.appendChild(text("td", s ? s.verdict : "", s ? s.verdict : ""));
  const act = document.createElement("td");
  if (job.status === "finished") {
    const a = text("a", "report");
    a.href = job.links.report;
    a.className = "report-link";
    act.appendChild(a);
    act.appendChild(document.createTextNode(" "));
    const d = text("a", "parquet");
    d.href = job.links.scenarios;
    act.appendChild(d);
  } else if (job.status === "queued" || job.status === "running") {
    const b = text("button", "cancel");
    b.onclick = () => cancel(job.id);
    act.appendChild(b);
  } else if (job.error) {
    act.appendChild(text("span", job.error, "error-line"));
  }
  tr.appendChild(act);
  return tr;
}

const SVG = "http://www.w3.org/2000/svg";
function svg(tag, attrs) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
}

// Arrival rate (with its confidence interval) of each finished job, oldest first.
function historyPlot(name, runs) {
  const W = 260, H = 120, L = 34, B = 18;
  const box = document.createElement("div");
  box.className = "mission";
  box.appendChild(text("h3", name));
  const g = svg("svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}`, role: "img" });
  const y = (r) => (H - B) - r * (H - B - 6);
  for (const t of [0, 0.5, 1]) {
    g.appendChild(svg("line", { x1: L, x2: W - 4, y1: y(t), y2: y(t), stroke: "#e6eaee" }));
    const lab = svg("text", { x: L - 4, y: y(t) + 4, "text-anchor": "end", "font-size": 10 });
    lab.textContent = 100 * t + "%";
    g.appendChild(lab);
  }
  const n = runs.length;
  runs.forEach((r, i) => {
    const x = L + 8 + (n > 1 ? (i * (W - L - 20)) / (n - 1) : 0);
    const colour = r.verdict === "safe" ? "#1a7f37" : "#b3261e";
    if (r.lower != null) {
      g.appendChild(svg("line", { x1: x, x2: x, y1: y(r.lower), y2: y(r.upper), stroke: colour }));
    }
    const dot = svg("circle", { cx: x, cy: y(r.arrival || 0), r: 3.5, fill: colour });
    const tip = svg("title", {});
    tip.textContent = `${r.id}: ${pct(r.arrival)} arrival, ${r.verdict}`;
    dot.appendChild(tip);
    g.appendChild(dot);
  });
  const axis = svg("text", { x: W / 2, y: H - 3, "text-anchor": "middle", "font-size": 10 });
  axis.textContent = "finished jobs, oldest first";
  g.appendChild(axis);
  box.appendChild(g);
  return box;
}

async function refresh() {
  try {
    const r = await fetch("/api/jobs", { headers: headers() });
    if (!r.ok) {
      $("#message").textContent = (await r.json()).error;
      return;
    }
    const body = $("#jobs tbody");
    body.replaceChildren(...(await r.json()).jobs.reverse().map(row));
    const h = await fetch("/api/missions", { headers: headers() });
    if (h.ok) {
      const m = (await h.json()).missions;
      $("#history").replaceChildren(...Object.entries(m).map(([k, v]) => historyPlot(k, v)));
    }
  } catch (e) {
    $("#message").textContent = "server unreachable: " + e;
  }
}

loadShipped();
refresh();
setInterval(refresh, 1000);
