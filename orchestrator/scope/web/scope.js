// cosim scope: the page. Live runs come over a WebSocket (/ws), recorded runs from /api/data.
// Everything the page plots is in window.scope (the tests read it there, not from pixels).
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const TOKEN = new URLSearchParams(location.search).get("token");
  const url = (path) => (TOKEN ? path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN) : path);
  const COLORS = ["#1565c0", "#e65100", "#2e7d32", "#6a1b9a", "#c62828", "#00838f", "#5d4037", "#ad1457"];
  const DASHES = [null, [7, 4], [2, 3], [10, 3, 2, 3], [4, 4], [1, 2]];
  const FINAL = ["completed", "failed", "interrupted", "lost"];
  const KEEP_S = 60;            // live: seconds of the run kept in the page
  const RENDER_MS = 100;        // live: at most 10 redraws a second

  const S = {
    mode: null, views: [], conventions: {}, runs: [], describe: {}, status: null,
    picked: [], paused: false, window: 10, charts: [], seq: 0, dirty: false,
    live: { time: [], cols: {} }, range: null, ws: null, frames: 0,
  };
  window.scope = {
    state: S,
    ready: false,
    // the live buffer of one column: {time, values} as received (raw, before any display scale)
    series: (name) => ({ time: S.live.time.slice(), values: (S.live.cols[name] || []).slice() }),
    // what a chart plots: [x, y1, y2, ...] (display scale applied) and the series' names
    plotted: (id) => {
      const c = S.charts.find((k) => k.id === id);
      return c ? { names: c.series.map((s) => s.name), runs: c.series.map((s) => s.run), whole: c.whole,
        data: c.u ? c.u.data : null } : null;
    },
    charts: () => S.charts.map((c) => c.id),
  };

  // -- the charts ---------------------------------------------------------------------------------
  function runColumns(run) {
    return S.mode === "live" ? S.columns || [] : S.runs[run].columns;
  }

  function resolveView(view) {
    const out = [];
    const nRuns = S.mode === "live" ? 1 : S.runs.length;
    view.series.forEach((spec, k) => {
      for (let run = 0; run < nRuns; run++) {
        const name = spec.names.find((n) => runColumns(run).includes(n));
        if (name) out.push({ run, name, label: spec.label, scale: spec.scale, color: COLORS[k % COLORS.length] });
      }
    });
    return out;
  }

  function allViews() {
    const picked = S.picked.map((name) => ({ id: "pick:" + name, title: name, unit: "", picked: true,
      series: [{ names: [name], label: name.split(".").pop(), scale: 1 }] }));
    return S.views.concat(picked);
  }

  // a live chart out of view is not redrawn (a page costs the machine what it shows)
  const visibility = new IntersectionObserver((entries) => {
    for (const e of entries) {
      const c = S.charts.find((k) => k.el === e.target);
      if (!c) continue;
      c.visible = e.isIntersecting;
      if (c.visible && c.stale) S.dirty = true;
    }
  });

  function buildCharts() {
    visibility.disconnect();
    S.charts.forEach((c) => c.u && c.u.destroy());
    S.charts = [];
    const root = $("charts");
    root.textContent = "";
    for (const view of allViews()) {
      const series = resolveView(view);
      if (!series.length) continue;
      const el = document.createElement("section");
      el.className = "chart";
      el.id = "chart-" + view.id.replace(/[^\w-]/g, "_");
      const head = document.createElement("div");
      head.className = "head";
      head.innerHTML = '<span class="name"></span><span class="unit note"></span><span class="note extra"></span>';
      head.querySelector(".name").textContent = view.title;
      head.querySelector(".unit").textContent = view.unit ? "[" + view.unit + "]" : "";
      if (view.picked) {
        const b = document.createElement("button");
        b.textContent = "remove";
        b.onclick = () => togglePick(view.series[0].names[0], false);
        head.appendChild(b);
      }
      el.appendChild(head);
      root.appendChild(el);
      const chart = { id: view.id, view, series, el, head, u: null, visible: true, stale: false };
      chart.u = new uPlot(chartOptions(chart), emptyData(chart), el);
      S.charts.push(chart);
      visibility.observe(el);
    }
    S.dirty = true;
    render(true);
  }

  function emptyData(chart) {
    if (chart.view.render === "histogram") return [[0], [null]];
    return [[], ...chart.series.map(() => [])];
  }

  function width() {
    return Math.max(400, $("charts").clientWidth - 14);
  }

  function chartOptions(chart) {
    const view = chart.view;
    if (view.render === "histogram") return histogramOptions(chart);
    const bits = view.render === "bits";
    const series = [{ label: "t [s]", value: (u, v) => (v == null ? "-" : v.toFixed(4)) }];
    const lanes = bits ? bitNames() : [];
    if (bits) {
      lanes.forEach((name, k) => series.push({ label: name, stroke: COLORS[k % COLORS.length], width: 2,
        paths: uPlot.paths.stepped({ align: 1 }), value: (u, v) => (v == null ? "-" : (v - 1.5 * k) > 0.5 ? "1" : "0") }));
    } else {
      chart.series.forEach((s) => series.push({
        label: (S.mode === "recorded" && S.runs.length > 1 ? S.runs[s.run].label + ": " : "") + s.label,
        stroke: s.color, width: 1.25, dash: DASHES[s.run % DASHES.length] || undefined, spanGaps: true,
        paths: view.id === "counts" ? uPlot.paths.stepped({ align: 1 }) : undefined,
      }));
    }
    const axes = [{ label: "time [s]", size: 36 }, { size: 64 }];
    if (bits) {
      // a logic analyser's lanes: bit k is drawn at 1.5 k (0) or 1.5 k + 1 (1)
      axes[1] = { size: 150, splits: () => lanes.flatMap((_, k) => [1.5 * k, 1.5 * k + 1]),
        values: () => lanes.flatMap((name) => [name + "  0", "1"]) };
    }
    return {
      width: width(), height: bits ? 70 + 40 * lanes.length : 180,
      series, axes,
      scales: { x: { time: false }, y: bits ? { range: [-0.25, 1.5 * lanes.length] } : { auto: true } },
      cursor: { sync: { key: "cosim-t", setSeries: false }, drag: { x: true, y: false, setScale: true },
        bind: { dblclick: (u, targ, handler) => (e) => (S.mode === "recorded" ? (fullView(), null) : handler(e)) } },
      legend: { live: true },
      hooks: { setScale: [(u, key) => key === "x" && onZoom(u)] },
    };
  }

  function bitNames() {
    return Object.keys(S.conventions.status_bits || {});
  }

  function histogramOptions(chart) {
    const edges = () => (histogram(chart.series[0].run) || {}).edges_ms || [];
    const label = (i) => {
      const e = edges();
      if (!e.length) return "";
      return i === 0 ? "< " + e[0] : i >= e.length ? "> " + e[e.length - 1] : e[i - 1] + "-" + e[i];
    };
    return {
      width: width(), height: 180,
      series: [{ label: "lateness [ms]", value: (u, v) => (v == null ? "-" : label(v)) },
        { label: "samples", fill: "#1565c055", stroke: "#1565c0", paths: uPlot.paths.bars({ size: [0.8, 60] }),
          points: { show: false } }],
      scales: { x: { time: false, range: (u, lo, hi) => [lo - 0.5, hi + 0.5] }, y: { distr: 3, range: (u, lo, hi) => [0.5, Math.max(10, (hi || 1) * 2)] } },
      axes: [{ label: "lateness [ms]", size: 36, splits: (u) => u.data[0], values: (u, vals) => vals.map(label) },
        { size: 64 }],
      cursor: { drag: { x: false, y: false } },
    };
  }

  function histogram(run) {
    if (S.mode === "live") return S.status && S.status.lateness;
    return S.runs[run] && S.runs[run].lateness;
  }

  // -- data into charts -------------------------------------------------------------------------------
  function liveData(chart, first) {
    const x = S.live.time.slice(first);
    if (chart.view.render === "bits") {
      const status = (S.live.cols[chart.series[0].name] || []).slice(first);
      return [x, ...bitLanes(status)];
    }
    return [x, ...chart.series.map((s) => scaled((S.live.cols[s.name] || []).slice(first), s.scale))];
  }

  function bitLanes(status) {
    return Object.values(S.conventions.status_bits || {}).map((bit, k) =>
      status.map((v) => (v == null ? null : 1.5 * k + ((v & bit) ? 1 : 0))));
  }

  function scaled(values, scale) {
    return scale === 1 ? values : values.map((v) => (v == null ? null : v * scale));
  }

  function histogramData(chart) {
    const h = histogram(chart.series[0].run);
    if (!h || !h.counts) return [[0], [null]];
    return [h.counts.map((_, i) => i), h.counts.map((c) => (c > 0 ? c : null))];
  }

  function render(force, everyChart) {
    if (S.mode !== "live" || (!S.dirty && !force) || (S.paused && !force) || document.hidden) return;
    S.dirty = false;
    const time = S.live.time;
    const t1 = time.length ? time[time.length - 1] : 0;
    const first = lowerBound(time, t1 - S.window);
    for (const c of S.charts) {
      if (!c.visible && !everyChart) { c.stale = true; continue; }  // drawn when scrolled into view
      c.stale = false;
      if (c.view.render === "histogram") c.u.setData(histogramData(c));
      else c.u.setData(liveData(c, first));
      updateNote(c);
    }
  }

  function lowerBound(a, x) {
    let lo = 0, hi = a.length;
    while (lo < hi) { const mid = (lo + hi) >> 1; if (a[mid] < x) lo = mid + 1; else hi = mid; }
    return lo;
  }

  function updateNote(c) {
    const note = c.head.querySelector(".extra");
    if (c.view.render === "histogram") {
      const h = histogram(c.series[0].run);
      note.textContent = h && h.n ? `p50 ${fmt(h.p50)} ms, p99 ${fmt(h.p99)} ms, max ${fmt(h.max)} ms over ${h.n} samples` : "";
    }
  }

  const fmt = (v, d = 3) => (v == null || !isFinite(v) ? "-" : Number(v).toFixed(d));

  // -- live --------------------------------------------------------------------------------------------
  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(proto + "//" + location.host + url("/ws"));
    S.ws = ws;
    ws.onmessage = (ev) => onLive(JSON.parse(ev.data));
    ws.onclose = () => {
      if (!S.status || !FINAL.includes(S.status.state)) {
        showState("lost", "the page lost its connection to the run (the run's process ended, or the network)");
      } else {
        $("help").textContent = "The run has ended and its server has closed; this page keeps what it showed. " +
          (S.describe.output ? "The whole run: cosim scope " + S.describe.output : "");
      }
    };
  }

  function onLive(msg) {
    if (msg.type === "hello") {
      S.mode = "live";
      S.describe = msg.describe || {};
      S.conventions = msg.conventions || {};
      S.columns = msg.columns || [];
      $("what").textContent = describeRun(S.describe);
      $("stop").hidden = false;
      onStatus(msg.status);
      buildCharts();
      buildPicker();
      subscribe();
      window.scope.ready = true;
      return;
    }
    if (msg.type !== "rows") return;
    if (msg.status) onStatus(msg.status);
    if (msg.seq !== S.seq || !msg.time || !msg.time.length) {
      if (msg.status) { S.dirty = true; }
      return;
    }
    S.frames++;
    append(msg);
  }

  function append(msg) {
    const L = S.live;
    L.time.push(...msg.time);
    for (const [name, values] of Object.entries(msg.cols)) {
      (L.cols[name] = L.cols[name] || []).push(...values);
    }
    const last = L.time[L.time.length - 1];
    let cut = 0;
    while (cut < L.time.length && L.time[cut] < last - KEEP_S) cut++;
    if (cut > 0) {
      L.time.splice(0, cut);
      for (const v of Object.values(L.cols)) v.splice(0, cut);
    }
    S.dirty = true;
  }

  function neededColumns() {
    const names = new Set();
    S.charts.forEach((c) => c.series.forEach((s) => names.add(s.name)));
    S.picked.forEach((n) => names.add(n));
    return [...names];
  }

  function subscribe() {
    if (!S.ws || S.ws.readyState !== WebSocket.OPEN) return;
    S.seq += 1;
    S.live = { time: [], cols: {} };
    S.ws.send(JSON.stringify({ subscribe: neededColumns(), window: Math.max(S.window, 10), seq: S.seq }));
  }

  function describeRun(d) {
    const base = (p) => String(p).split("/").pop();
    const what = d.kind === "hil" ? "HIL on " + d.rig : "run";
    $("what").title = d.command || "";
    return what + " of " + base(d.system || "?") + (d.output ? " -> " + base(d.output) : "");
  }

  function onStatus(st) {
    if (!st) return;
    const wasFinal = S.status && FINAL.includes(S.status.state);
    S.status = st;
    const final = FINAL.includes(st.state);
    if (final && !wasFinal) setTimeout(() => render(true, true), 0);  // the run's end: every chart, once
    showState(st.state, final ? endText(st) : st.stop_requested ? "stop requested: the run stops at its next step" : "");
    const t = st.t == null ? "-" : st.t.toFixed(3);
    $("t").textContent = "t = " + t + (st.stop_time != null ? " / " + st.stop_time + " s" : " s");
    const p = $("progress");
    if (st.stop_time != null && st.t != null) {
      p.hidden = false;
      p.value = (st.t - st.start_time) / Math.max(1e-12, st.stop_time - st.start_time);
    }
    const rtf = st.rtf == null ? "-" : st.rtf.toFixed(3);
    const target = S.describe.kind === "hil" ? "paced by the rig" : st.target_rtf == null ? "as fast as it can" : "target " + st.target_rtf;
    const drops = (st.dropped_frames || 0) + (st.dropped_rows || 0);
    $("rates").textContent = `real-time factor ${rtf} (${target})` + (drops ? ` · display skipped ${st.dropped_frames || 0} frames, ${st.dropped_rows || 0} rows` : "");
    timingText(st);
    $("stop").disabled = final || st.stop_requested;
  }

  function timingText(st) {
    const h = st.lateness;
    const el = $("timing");
    el.textContent = "";
    if (!h) return;
    const parts = [["lateness p99", fmt(h.p99) + " ms", false], ["max", fmt(h.max) + " ms", false],
      ["misses", st.misses == null ? "-" : st.misses, st.misses > 0], ["lost", st.lost == null ? "-" : st.lost, st.lost > 0]];
    parts.forEach(([k, v, bad], i) => {
      const span = document.createElement("span");
      span.textContent = (i ? " · " : "") + k + " " + v;
      if (bad) span.className = "bad";
      el.appendChild(span);
    });
  }

  function endText(st) {
    const exit = st.exit == null ? "" : " (exit status " + st.exit + ")";
    if (st.state === "completed") return "completed" + exit;
    if (st.state === "interrupted") return "interrupted: " + (st.message || "stopped") + exit;
    if (st.state === "failed") return "failed: " + (st.message || "") + exit;
    return st.message || st.state;
  }

  function showState(state, text) {
    const el = $("state");
    el.dataset.state = state;
    el.textContent = state;
    const m = $("message");
    m.hidden = !text;
    m.dataset.state = state;
    m.textContent = text || "";
  }

  // -- recorded ------------------------------------------------------------------------------------------
  async function loadRecorded(info) {
    S.mode = "recorded";
    S.runs = info.runs;
    S.conventions = info.conventions || {};
    showState("recorded", "");
    $("what").textContent = S.runs.map((r) => r.label).join(" + ");
    $("window-box").hidden = true;
    $("pause").hidden = true;
    $("full").hidden = false;
    $("t").textContent = `t = ${fmt(Math.min(...S.runs.map((r) => r.t0)))} .. ${fmt(Math.max(...S.runs.map((r) => r.t1)))} s`;
    runLegend();
    $("help").textContent = "Drag to zoom, shift-drag or the arrow keys to pan, the wheel to zoom at the cursor, " +
      "double-click or 'full view' for the whole run.";
    buildCharts();
    buildPicker();
    await fullView();
    window.scope.ready = true;
  }

  function runLegend() {
    const el = $("runs");
    el.hidden = false;
    el.textContent = "";
    S.runs.forEach((r, i) => {
      const d = document.createElement("span");
      const sw = document.createElement("span");
      sw.className = "swatch" + (i ? " dashed" : "");
      d.appendChild(sw);
      const st = r.meta && r.meta.status ? " (" + r.meta.status + (r.meta.error ? ": " + r.meta.error : "") + ")" : "";
      d.appendChild(document.createTextNode(`${r.label}: ${r.rows} rows, ${fmt(r.t0)}..${fmt(r.t1)} s${st}`));
      el.appendChild(d);
    });
  }

  function fullView() {
    if (S.mode !== "recorded") return null;
    const t0 = Math.min(...S.runs.map((r) => r.t0));
    const t1 = Math.max(...S.runs.map((r) => r.t1));
    return fetchRange(t0, t1);
  }

  let zoomGuard = false;
  let zoomTimer = null;
  function onZoom(u) {
    if (zoomGuard || S.mode !== "recorded") return;
    const { min, max } = u.scales.x;
    if (min == null || max == null || !isFinite(min) || !isFinite(max)) return;
    if (S.range && Math.abs(min - S.range[0]) < 1e-12 && Math.abs(max - S.range[1]) < 1e-12) return;
    setAllX(min, max, u);
    clearTimeout(zoomTimer);
    zoomTimer = setTimeout(() => fetchRange(min, max), 120);
  }

  function setAllX(min, max, except) {
    zoomGuard = true;
    S.range = [min, max];
    S.charts.forEach((c) => { if (c.u !== except && c.view.render !== "histogram") c.u.setScale("x", { min, max }); });
    zoomGuard = false;
  }

  async function fetchRange(t0, t1) {
    const points = Math.round(width() * 1.5);
    const charts = S.charts.filter((c) => c.view.render !== "histogram");
    const got = await Promise.all(charts.map((c) => fetchChart(c, t0, t1, points)));
    charts.forEach((c, i) => {
      c.whole = got[i].every((d) => d.whole);
      zoomGuard = true;
      c.u.setData(recordedData(c, got[i]), false);
      c.u.setScale("x", { min: t0, max: t1 });
      zoomGuard = false;
    });
    S.charts.filter((c) => c.view.render === "histogram").forEach((c) => { c.u.setData(histogramData(c)); updateNote(c); });
    S.range = [t0, t1];
  }

  // one request per run of the chart: its columns, about as many rows as the chart has pixels
  function fetchChart(chart, t0, t1, points) {
    const runs = [...new Set(chart.series.map((s) => s.run))];
    return Promise.all(runs.map(async (run) => {
      const names = chart.series.filter((s) => s.run === run).map((s) => s.name);
      const q = `/api/data?run=${run}&cols=${encodeURIComponent(names.join(","))}&t0=${t0}&t1=${t1}&points=${points}`;
      return Object.assign(await (await fetch(url(q))).json(), { run });
    }));
  }

  function recordedData(chart, got) {
    const order = [];  // the chart's series, as the joined table has them (run by run)
    const tables = got.map((d) => {
      const cols = chart.series.filter((s) => s.run === d.run);
      order.push(...cols);
      if (chart.view.render === "bits") return [d.time, ...bitLanes(d.cols[cols[0].name] || [])];
      return [d.time, ...cols.map((s) => scaled(d.cols[s.name] || [], s.scale))];
    });
    if (tables.length === 1) return tables[0];
    const joined = uPlot.join(tables);
    return [joined[0], ...chart.series.map((s) => joined[1 + order.indexOf(s)])];
  }

  function pan(fraction) {
    if (!S.range) return;
    const [a, b] = S.range;
    const d = (b - a) * fraction;
    setAllX(a + d, b + d, null);
    fetchRange(a + d, b + d);
  }

  function zoomAt(u, factor, x) {
    const { min, max } = u.scales.x;
    const at = x == null ? (min + max) / 2 : x;
    const a = at - (at - min) * factor;
    const b = at + (max - at) * factor;
    setAllX(a, b, null);
    clearTimeout(zoomTimer);
    zoomTimer = setTimeout(() => fetchRange(a, b), 120);
  }

  function bindPanZoom() {
    document.addEventListener("keydown", (e) => {
      if (S.mode !== "recorded" || e.target.tagName === "INPUT") return;
      if (e.key === "ArrowLeft") pan(-0.2);
      else if (e.key === "ArrowRight") pan(0.2);
      else if (e.key === "0") fullView();
    });
    $("charts").addEventListener("wheel", (e) => {
      if (S.mode !== "recorded") return;
      const c = S.charts.find((k) => k.u && k.u.over.contains(e.target));
      if (!c || c.view.render === "histogram") return;
      e.preventDefault();
      const rect = c.u.over.getBoundingClientRect();
      zoomAt(c.u, e.deltaY > 0 ? 1.25 : 0.8, c.u.posToVal(e.clientX - rect.left, "x"));
    }, { passive: false });
    let drag = null;
    $("charts").addEventListener("mousedown", (e) => {
      const c = S.charts.find((k) => k.u && k.u.over.contains(e.target));
      if (!e.shiftKey || !c || S.mode !== "recorded") return;
      e.stopPropagation();
      drag = { u: c.u, x: e.clientX, range: S.range.slice() };
    }, true);
    window.addEventListener("mousemove", (e) => {
      if (!drag) return;
      const per = (drag.range[1] - drag.range[0]) / drag.u.over.clientWidth;
      const d = -(e.clientX - drag.x) * per;
      setAllX(drag.range[0] + d, drag.range[1] + d, null);
    });
    window.addEventListener("mouseup", () => {
      if (drag) { drag = null; fetchRange(S.range[0], S.range[1]); }
    });
  }

  // -- signals picker ------------------------------------------------------------------------------------
  function buildPicker() {
    const box = $("choices");
    box.textContent = "";
    const groups = S.mode === "live" ? [["", S.columns]] : S.runs.map((r) => [r.label, r.columns]);
    const seen = new Set();
    for (const [label, columns] of groups) {
      if (label && groups.length > 1) {
        const g = document.createElement("div");
        g.className = "group";
        g.textContent = label;
        box.appendChild(g);
      }
      for (const name of columns) {
        if (name === "time" || name === "wall" || (groups.length > 1 && seen.has(name))) continue;
        seen.add(name);
        const l = document.createElement("label");
        l.dataset.name = name;
        const cb = document.createElement("input");
        cb.type = "checkbox";
        cb.value = name;
        cb.checked = S.picked.includes(name);
        cb.onchange = () => togglePick(name, cb.checked);
        l.appendChild(cb);
        l.appendChild(document.createTextNode(" " + name));
        box.appendChild(l);
      }
    }
  }

  function togglePick(name, on) {
    S.picked = S.picked.filter((n) => n !== name);
    if (on) S.picked.push(name);
    const cb = document.querySelector(`#choices input[value="${CSS.escape(name)}"]`);
    if (cb) cb.checked = on;
    buildCharts();
    if (S.mode === "live") subscribe();
    else if (S.range) fetchRange(S.range[0], S.range[1]);
  }

  // -- controls ------------------------------------------------------------------------------------------
  function bindControls() {
    $("pause").onclick = () => {
      S.paused = !S.paused;
      $("pause").textContent = S.paused ? "resume" : "pause";
      $("pause").setAttribute("aria-pressed", String(S.paused));
      if (!S.paused) render(true);
    };
    $("window").onchange = () => {
      const before = S.window;
      S.window = Number($("window").value);
      if (S.window > before && S.window > 10) subscribe(); else render(true);
    };
    $("pick").onclick = () => { $("picker").hidden = !$("picker").hidden; };
    $("filter").oninput = () => {
      const f = $("filter").value.toLowerCase();
      document.querySelectorAll("#choices label").forEach((l) => { l.hidden = !l.dataset.name.toLowerCase().includes(f); });
    };
    $("full").onclick = () => fullView();
    $("stop").onclick = () => { $("confirm").hidden = false; $("confirm-cancel").focus(); };
    $("confirm-cancel").onclick = () => { $("confirm").hidden = true; };
    $("confirm-stop").onclick = requestStop;
    window.addEventListener("resize", () => S.charts.forEach((c) => c.u.setSize({ width: width(), height: c.u.height })));
  }

  async function requestStop() {
    $("confirm").hidden = true;
    $("stop").disabled = true;
    try {
      const r = await fetch(url("/api/stop"), { method: "POST", headers: { "Content-Type": "application/json", "X-Cosim-Scope": "stop" },
        body: JSON.stringify({ confirm: "stop" }) });
      const answer = await r.json();
      const st = S.status || { state: "running" };
      if (!FINAL.includes(st.state)) {  // the outcome may have come first: it stays
        showState(st.state, answer.stopping ? "stop requested: the run stops at its next step" : "not stopped: " + answer.message);
      }
    } catch (e) {
      if (!S.status || !FINAL.includes(S.status.state)) showState("lost", "the stop request did not reach the run: " + e);
    }
  }

  async function start() {
    bindControls();
    bindPanZoom();
    setInterval(() => render(false), RENDER_MS);
    const info = await (await fetch(url("/api/info"))).json();
    S.views = info.views;
    if (info.mode === "live") connect();
    else await loadRecorded(info);
  }

  start().catch((e) => showState("failed", "the page could not start: " + e));
})();
