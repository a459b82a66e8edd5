// traction console: live plots over a WebSocket, the operator's controls.
"use strict";
(function () {
  const WINDOW_S = 10;
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  const tokenBox = $("token");
  tokenBox.value = params.get("token") || "";
  // what the browser test reads: update times, latencies (loop row -> drawn), rows drawn
  const probe = (window.traction = {
    updates: [], latency_ms: [], draw_ms: [], rows: 0, events: [], status: null, control: null,
  });

  let cols = {}, maxPoints = 500, me = null, holder = null, ws = null, ready = false, pending = [];
  let drawing = false, last = {};

  const traces = [
    ["Fg_target_N", "F_g*", "y", "#1d4ed8", "dash"], ["Fg_est_N", "F_g est.", "y", "#1d4ed8", "solid"],
    ["Fg_true_N", "F_g true", "y", "#93c5fd", "dot"], ["Fp_target_N", "F_p*", "y", "#c2410c", "dash"],
    ["Fp_est_N", "F_p est.", "y", "#c2410c", "solid"], ["Fp_true_N", "F_p true", "y", "#fdba74", "dot"],
    ["dp_est_mm", "d_p est.", "y2", "#047857", "solid"], ["dp_true_mm", "d_p true", "y2", "#6ee7b7", "dot"],
    ["dl_mm", "d_l (lower driver)", "y2", "#6b7280", "solid"],
    ["u1_mm_s", "u1 (lower) sent", "y3", "#7c3aed", "solid"], ["u2_mm_s", "u2 (upper) sent", "y3", "#db2777", "solid"],
  ];

  function initPlot() {
    const data = traces.map(([, name, yaxis, color, dash]) => ({
      x: [], y: [], name, yaxis, type: "scatter", mode: "lines", line: { color, dash, width: 1.6 },
    }));
    const layout = {
      margin: { l: 60, r: 16, t: 10, b: 40 }, height: 660, showlegend: true,
      legend: { orientation: "h", y: 1.06, font: { size: 11 } },
      grid: { rows: 3, columns: 1, pattern: "coupled", roworder: "top to bottom" },
      xaxis: { title: { text: "t (s)" } },
      yaxis: { title: { text: "force (N)" } }, yaxis2: { title: { text: "position (mm)" } },
      yaxis3: { title: { text: "command (mm/s)" } },
    };
    return Plotly.newPlot("plots", data, layout, { displayModeBar: false, responsive: true });
  }

  function draw(rows) {
    if (!rows.length) return;
    const x = [], y = [];
    const it = cols.t_s;
    for (const [c] of traces) {
      const j = cols[c], xs = [], ys = [];
      for (const r of rows) { xs.push(r[it]); ys.push(r[j]); }
      x.push(xs); y.push(ys);
    }
    const newest = rows[rows.length - 1];
    drawing = true;
    const t0 = performance.now();
    Plotly.extendTraces("plots", { x, y }, traces.map((_, i) => i), maxPoints).then(() => {
      requestAnimationFrame(() => {
        const now = performance.timeOrigin + performance.now();
        probe.updates.push(now);
        probe.draw_ms.push(performance.now() - t0);
        probe.latency_ms.push(now - newest[cols.t_unix_ns] / 1e6);
        probe.rows += rows.length;
        drawing = false;
        if (pending.length) { const p = pending; pending = []; draw(p); }
      });
    });
  }

  const fmt = (v, d = 3) => (v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(d));
  const MODES = ["normal", "hold", "backoff", "release", "stop"];

  function showStatus(st, row) {
    probe.status = st;
    if (row) {
      $("s-time").textContent = fmt(row[cols.t_s], 2) + " s";
      const m = MODES[row[cols.sup_mode]] || "?";
      const el = $("s-mode"); el.textContent = m; el.className = "mode " + m;
      $("s-forces").textContent = fmt(row[cols.Fg_est_N]) + " / " + fmt(row[cols.Fp_est_N]) + " N";
      last = row;
      probe.last = Object.fromEntries(Object.entries(cols).map(([c, j]) => [c, row[j]]));
    }
    $("s-phase").textContent = st.phase || "–";
    $("s-state").textContent = st.state || "none";
    $("s-cuts").textContent = st.cuts === undefined || st.cuts === null ? "–" : st.cuts;
    const l = st.link || {};
    $("s-link").textContent = l.kind === "serial"
      ? `${l.frames} frames, ${l.frames_lost} lost, ${l.stale_reads} stale` : (l.kind || "–");
    const t = st.timing || {};
    $("s-loop").textContent = t.cycles === undefined ? "–"
      : `${t.period_ms} ms, ${t.cycles} cycles, ${t.misses === null ? "no deadlines" : t.misses + " missed"}`;
    const u = probe.updates, n = u.length;
    const rate = n > 10 ? (10 / ((u[n - 1] - u[n - 11]) / 1000)).toFixed(0) : "–";
    const lat = probe.latency_ms.length ? probe.latency_ms[probe.latency_ms.length - 1].toFixed(0) : "–";
    $("s-page").textContent = `${rate} Hz, ${lat} ms behind`;
    const resection = !!st.state, phase = st.phase || "run";
    const aborting = ["release", "move_out", "ease", "aborted"].includes(phase) || st.ended;
    $("b-cut").disabled = !resection || st.state !== "hold" || aborting || st.cutting;
    $("b-yes").disabled = $("b-no").disabled = !resection || st.state !== "check" || aborting;
    $("b-pause").disabled = phase !== "run" || st.ended;
    $("b-resume").disabled = phase !== "paused";
    $("b-abort").disabled = aborting;
    // a page that views only (another holds control), or a run that has ended: no controls
    const viewOnly = (holder !== null && holder !== me) || probe.ended;
    if (viewOnly) document.querySelectorAll("button").forEach((b) => { b.disabled = true; });
  }

  function addEvents(events) {
    const ul = $("events");
    for (const e of events) {
      probe.events.push(e);
      if (e.kind.endsWith("_cleared") || e.kind.endsWith("clip_end")) continue;
      const li = document.createElement("li");
      li.className = e.source + (e.kind === "operator_refused" ? " refused" : "");
      li.innerHTML = `<span class="t"></span><b></b> <span class="m"></span>`;
      li.querySelector(".t").textContent = fmt(e.t_s, 2);
      li.querySelector("b").textContent = e.kind;
      li.querySelector(".m").textContent = e.message;
      ul.prepend(li);
      while (ul.children.length > 60) ul.removeChild(ul.lastChild);
    }
  }

  function showControl() {
    const c = $("control");
    probe.control = { me, holder };
    if (holder === me) { c.textContent = `you hold control (console:${me})`; c.className = "held"; }
    else if (holder) { c.textContent = `view only: console:${holder} holds control`; c.className = "view"; }
    else { c.textContent = "view only: enter the token to take control"; c.className = "view"; }
  }

  function send(action, value) {
    if (!ws || ws.readyState !== 1) return;
    ws.send(JSON.stringify({ type: "action", action, value, token: tokenBox.value.trim() || null }));
  }

  probe.send = send;  // what a button does, for scripts (the server decides, and logs it)

  function connect() {
    // the token, where the page has it, comes with the socket too: a page that brings it is
    // taken even when the viewers' pages are all taken (the operator is never locked out)
    const t = tokenBox.value.trim();
    ws = new WebSocket(`ws://${location.host}/ws` + (t ? `?token=${encodeURIComponent(t)}` : ""));
    ws.onopen = () => { $("conn").textContent = "live"; };
    let welcomed = false;
    ws.onclose = (ev) => {
      probe.ended = true;
      probe.refused = !welcomed;  // never let in (all pages taken): the token lets it in
      probe.closed = { code: ev.code, reason: ev.reason };
      if (!$("conn").textContent.startsWith("the run")) {
        $("conn").textContent = `disconnected (${ev.code}${ev.reason ? ": " + ev.reason : ""})`;
      }
    };
    ws.onmessage = (ev) => {
      const msg = JSON.parse(ev.data);
      if (msg.type === "welcome") {
        welcomed = true;
        cols = Object.fromEntries(msg.columns.map((c, i) => [c, i]));
        me = msg.client; holder = msg.holder;
        maxPoints = Math.round(WINDOW_S * (msg.info.feed_hz || 50));
        $("run").textContent = msg.info.run || "";
        if (msg.info.Fg_max_N) { $("fg").max = msg.info.Fg_max_N; $("fp").max = msg.info.Fp_max_N; }
        initPlot().then(() => { ready = true; draw(msg.history); });
        addEvents(msg.events);
        showControl();
        if (tokenBox.value) ws.send(JSON.stringify({ type: "hello", token: tokenBox.value.trim() }));
      } else if (msg.type === "data") {
        addEvents(msg.events);
        showStatus(msg.status, msg.rows.length ? msg.rows[msg.rows.length - 1] : null);
        if (!ready || drawing) {  // drawn with the next frame; no more than the plot holds
          pending.push(...msg.rows);
          if (pending.length > maxPoints) pending.splice(0, pending.length - maxPoints);
        } else draw(msg.rows);
      } else if (msg.type === "end") {
        probe.ended = true;
        $("conn").textContent = "the run has ended";
      } else if (msg.type === "control") {
        holder = msg.holder; showControl();
      }
    };
  }

  document.querySelectorAll("button[data-action]").forEach((b) =>
    b.addEventListener("click", () => send(b.dataset.action, b.dataset.value === undefined ? null : b.dataset.value === "true")));
  $("b-targets").addEventListener("click", () => {
    const v = {};
    if ($("fg").value !== "") v.Fg_N = Number($("fg").value);
    if ($("fp").value !== "") v.Fp_N = Number($("fp").value);
    send("set_targets", v);
  });
  tokenBox.addEventListener("change", () => {
    if (ws && ws.readyState === 1) ws.send(JSON.stringify({ type: "hello", token: tokenBox.value.trim() }));
    else if (probe.refused) { probe.refused = false; probe.ended = false; connect(); }  // again, with it
  });
  const KEYS = { c: "b-cut", y: "b-yes", n: "b-no", p: "b-pause", r: "b-resume", a: "b-abort", t: "b-targets" };
  for (const id of ["fg", "fp"]) {  // Enter in a target field sets it; Escape leaves it
    $(id).addEventListener("keydown", (e) => {
      if (e.key === "Enter") { e.preventDefault(); $("b-targets").click(); e.target.blur(); }
      if (e.key === "Escape") e.target.blur();
    });
  }
  tokenBox.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === "Escape") e.target.blur(); });
  // a click anywhere else leaves a field, so the shortcuts (abort among them) work again
  document.addEventListener("mousedown", (e) => {
    if (e.target.tagName !== "INPUT" && document.activeElement.tagName === "INPUT") document.activeElement.blur();
  });
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" || e.ctrlKey || e.metaKey || e.altKey) return;
    const id = KEYS[e.key.toLowerCase()];
    if (id && !$(id).disabled) { e.preventDefault(); $(id).click(); }
  });
  connect();
})();
