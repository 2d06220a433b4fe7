// canhil monitor: the page's glue (websocket in, plotly.js out). The server does the decoding.
"use strict";
(function () {
  const MAX_POINTS = 20000;  // per signal in the page (the server's rings hold more)
  const REDRAW_MS = 250;
  const state = {
    hello: null, generation: -1, store: {}, load: { t: [], v: [] }, panels: [], t: 0,
    paused: false, dirty: false, lastDraw: 0, updates: 0, tables: 0, ws: null, source: null,
  };
  window.canhilMonitor = state;  // for the browser tests and the curious
  const $ = (id) => document.getElementById(id);
  const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;",
    '"': "&quot;", "'": "&#39;" }[c]));
  const fmt = (x, d) => (x === null || x === undefined) ? "-" : Number(x).toFixed(d === undefined ? 3 : d);

  function connect() {
    const ws = new WebSocket(`ws://${location.host}/ws`);
    state.ws = ws;
    ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "ok"; };
    ws.onclose = () => {
      $("conn").textContent = "offline"; $("conn").className = "bad";
      setTimeout(connect, 1000);
    };
    ws.onmessage = (ev) => {
      const msg = JSON.parse(ev.data);
      if (msg.type === "hello") onHello(msg);
      else if (msg.type === "data") onData(msg);
      else if (msg.type === "table") onTable(msg);
    };
  }

  function send(cmd) { if (state.ws && state.ws.readyState === 1) state.ws.send(JSON.stringify(cmd)); }

  function onHello(msg) {
    state.hello = msg;
    state.store = {};
    const plots = $("plots");
    plots.innerHTML = "";
    state.panels = msg.panels.map((p, i) => {
      const div = document.createElement("div");
      div.className = "plot";
      div.id = `panel-${i}`;
      div.hidden = true;
      div.dataset.title = p.title;
      plots.appendChild(div);
      for (const key of p.signals) state.store[key] = state.store[key] || { t: [], v: [] };
      return { title: p.title, signals: p.signals, anchors: p.anchors || p.signals, div: div, drawn: false };
    });
    const src = msg.source;
    state.source = src;
    $("source").textContent = `${src.kind}: ${src.name}`;
    $("replay").hidden = src.kind !== "log";
    if (src.kind === "log") $("seek").max = String(src.duration);
  }

  function append(store, t, v) {
    const last = store.t.length ? store.t[store.t.length - 1] : -Infinity;
    for (let i = 0; i < t.length; i++) {
      if (t[i] > last) { store.t.push(t[i]); store.v.push(v[i]); }
    }
    const extra = store.t.length - MAX_POINTS;
    if (extra > 0) { store.t.splice(0, extra); store.v.splice(0, extra); }
  }

  function onData(msg) {
    if (msg.generation !== state.generation || msg.full) {
      state.generation = msg.generation;
      for (const key in state.store) state.store[key] = { t: [], v: [] };
      state.load = { t: [], v: [] };
    }
    for (const key in msg.signals) {
      if (!state.store[key]) state.store[key] = { t: [], v: [] };
      append(state.store[key], msg.signals[key][0], msg.signals[key][1]);
    }
    append(state.load, msg.load[0], msg.load[1].map((x) => 100 * x));
    state.t = msg.t;
    state.updates += 1;
    state.dirty = true;
    showEcu(msg.ecu);
    showSource(msg.source);
    $("clock").textContent = `t = ${fmt(msg.t, 2)} s, ${msg.frames} frames`;
    $("footer").textContent = `monitor process: ${fmt(msg.monitor_cpu_s, 2)} s CPU in decoding and statistics`;
    schedule();
  }

  function showSource(src) {
    state.source = src;
    if (src.kind !== "log") return;
    const seek = $("seek");
    if (document.activeElement !== seek) seek.value = String(src.position);
    $("position").textContent = `${fmt(src.position, 2)} / ${fmt(src.duration, 2)} s` +
      (src.paused ? " (paused)" : "") + (src.ended ? " (end)" : "");
    $("speed").value = String(src.speed);
  }

  function showEcu(ecu) {
    const s = ecu.status;
    if (s && s.Mode !== undefined) {
      const flags = ["FaultTimeout", "FaultCrc", "FaultCounter", "FaultPlausibility"]
        .filter((f) => s[f] !== undefined)
        .map((f) => `<span class="flag${s[f] ? " on" : ""}" data-flag="${f}">${f.replace("Fault", "")}</span>`).join("");
      $("ecu").innerHTML = `<div>mode <span class="mode ${esc(s.Mode)}" id="ecu-mode">${esc(s.Mode)}</span></div>` +
        `<div>controller <b id="ecu-controller">${esc(s.Controller)}</b></div>` +
        `<div>faults ${flags}</div><div>loop overruns <b id="ecu-overruns">${esc(s.LoopOverruns)}</b></div>`;
    }
    $("events").innerHTML = (ecu.events || []).slice().reverse().map((e) =>
      `<li>${fmt(e.t, 3)} s: ${esc(e.Mode)} ${esc(e.Controller)}` +
      ["FaultTimeout", "FaultCrc", "FaultCounter", "FaultPlausibility"].filter((f) => e[f]).map(
        (f) => ` <b>${f}</b>`).join("") + "</li>").join("");
    const d = ecu.diagnostics || {};
    if (d.messages && d.messages.length) {
      $("diag").innerHTML = (d.dtcs ? `<p><b>DTCs</b> (${fmt(d.dtcs.t, 2)} s): ${esc(d.dtcs.text)}</p>` : "") +
        "<ol class='events'>" + d.messages.slice().reverse().map((m) =>
          `<li>${fmt(m.t, 3)} s ${esc(m.id)}: ${esc(m.text)}</li>`).join("") + "</ol>";
    }
  }

  function onTable(msg) {
    state.tables += 1;
    const rows = msg.messages.map((m) => {
      const bad = (x) => x ? " class='bad'" : "";
      const e2e = m.e2e;
      const last = Object.entries(m.last || {}).filter(([k]) => k !== "CRC" && k !== "Counter")
        .map(([k, v]) => `${k}=${typeof v === "number" ? +v.toPrecision(6) : v}`).join(" ");
      return `<tr data-message="${esc(m.message)}"><td>${esc(m.message)}</td>` +
        `<td>0x${m.id.toString(16).toUpperCase()}</td><td class="count">${m.count}</td>` +
        `<td>${m.cycle_ms || "-"}</td><td class="period">${fmt(m.period_mean_ms)}</td>` +
        `<td>${fmt(m.period_p99_ms)}</td><td>${fmt(m.period_max_ms)}</td><td>${fmt(m.jitter_ms)}</td>` +
        `<td${bad(m.cycle_violations)}>${m.cycle_violations}</td><td${bad(m.timeouts)}>${m.timeouts}</td>` +
        `<td${bad(m.crc_errors)}>${e2e ? m.crc_errors : "-"}</td>` +
        `<td${bad(m.counter_repeated)}>${e2e ? m.counter_repeated : "-"}</td>` +
        `<td${bad(m.lost_frames)}>${e2e ? m.lost_frames : "-"}</td><td class="last">${esc(last)}</td></tr>`;
    });
    document.querySelector("#table tbody").innerHTML = rows.join("");
    const unknown = Object.entries(msg.unknown_ids || {}).map(([k, v]) => `${k} (${v})`).join(", ");
    $("summary").textContent = `${msg.frames} frames, ${msg.error_frames} error frames` +
      (msg.load_now !== null ? `, bus load ${fmt(100 * msg.load_now, 1)} % (last second)` : "") +
      (unknown ? `; ids not in the DBC: ${unknown}` : "");
  }

  function schedule() {
    if (state.paused || !state.dirty) return;
    const now = performance.now();
    const wait = state.lastDraw + REDRAW_MS - now;
    if (wait > 0) { if (!state.timer) state.timer = setTimeout(() => { state.timer = null; schedule(); }, wait); return; }
    state.lastDraw = now;
    state.dirty = false;
    draw();
  }

  function xrange() {
    if (!$("follow").checked) return undefined;
    const w = Number($("window").value);
    return w > 0 ? [Math.max(state.t - w, 0), Math.max(state.t, w)] : [0, Math.max(state.t, 1e-3)];
  }

  function windowed(store, range) {
    if (!range) return store;
    let lo = 0, hi = store.t.length;
    while (lo < hi) { const mid = (lo + hi) >> 1; if (store.t[mid] < range[0]) lo = mid + 1; else hi = mid; }
    lo = Math.max(lo - 1, 0);
    return { t: store.t.slice(lo), v: store.v.slice(lo) };
  }

  function layout(title, range, yaxis, rev) {
    const x = { title: { text: "s" }, automargin: true };
    if (range) { x.range = range; x.autorange = false; }
    return { title: { text: title, font: { size: 13 } }, margin: { l: 55, r: 10, t: 28, b: 30 },
      uirevision: rev, xaxis: x, yaxis: Object.assign({ automargin: true }, yaxis || {}),
      legend: { orientation: "h", y: 1.12, x: 1, xanchor: "right", font: { size: 11 } },
      showlegend: true };
  }

  function draw() {
    const range = xrange();
    const rev = range ? "follow" : "user";
    const signals = state.hello ? state.hello.signals : {};
    for (const p of state.panels) {
      const has = p.anchors.some((k) => state.store[k] && state.store[k].t.length);
      if (!has) continue;
      p.div.hidden = false;
      let yaxis = {};
      const traces = p.signals.map((k) => {
        const s = windowed(state.store[k] || { t: [], v: [] }, range);
        const info = signals[k] || {};
        const tr = { x: s.t, y: s.v, name: `${k}${info.unit ? " [" + info.unit + "]" : ""}`, type: "scatter",
          mode: "lines", line: { width: 1.5 } };
        if (info.choices) {
          tr.line.shape = "hv";
          const keys = Object.keys(info.choices).map(Number);
          yaxis = { tickvals: keys, ticktext: keys.map((k2) => info.choices[k2]), range: [Math.min(...keys) - 0.3,
            Math.max(...keys) + 0.3] };
        }
        return tr;
      });
      Plotly.react(p.div, traces, layout(p.title, range, yaxis, rev), { responsive: true, displaylogo: false });
      if (!p.drawn) {
        p.drawn = true;
        p.div.on("plotly_relayout", (ev) => { if (ev["xaxis.range[0]"] !== undefined) $("follow").checked = false; });
      }
    }
    const w = Number($("window").value);
    const loadRange = range ? [w > 0 ? Math.max(state.t - Math.max(w, 30), 0) : 0, Math.max(state.t, 1e-3)] : undefined;
    const lw = windowed(state.load, loadRange);
    Plotly.react($("load"), [{ x: lw.t, y: lw.v, type: "scatter", mode: "lines", name: "bus load %",
      line: { width: 1.5, color: "#555" } }], Object.assign(layout("", loadRange, { range: [0, 105], title: { text: "%" } },
      range ? "follow" : "user"), { showlegend: false, margin: { l: 45, r: 10, t: 10, b: 30 } }), { displaylogo: false });
  }

  $("pause").onclick = () => {
    state.paused = !state.paused;
    $("pause").textContent = state.paused ? "resume" : "pause";
    if (state.source && state.source.kind === "log") send({ cmd: state.paused ? "pause" : "play" });
    state.dirty = true;
    schedule();
  };
  $("play").onclick = () => send({ cmd: "toggle" });
  $("speed").onchange = () => send({ cmd: "speed", value: $("speed").value });
  $("seek").onchange = () => send({ cmd: "seek", t: Number($("seek").value) });
  $("window").onchange = () => { $("follow").checked = true; state.dirty = true; schedule(); };
  $("follow").onchange = () => { state.dirty = true; schedule(); };
  connect();
})();
