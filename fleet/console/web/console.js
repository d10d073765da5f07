// The operator console's page: the fleet on a Leaflet map, fed by one WebSocket.
// Messages are described in fleet/console/server.py; everything is lon/lat as on the bus.
"use strict";
(function () {
  const HIGHLIGHT_S = 8;    // a repaired path's recomputed legs stay highlighted this long
  const LOST_LINK_S = 3;    // no telemetry for this long: shown as lost-link
  const TABLE_HZ = Number(new URLSearchParams(location.search).get("table_hz") ?? 4);
  const $ = (sel) => document.querySelector(sel);
  const ll = (p) => [p[1], p[0]];                // [lon, lat] -> Leaflet [lat, lon]
  const lonlat = (l) => [l.lng, l.lat];
  // Text from the bus goes into HTML only escaped (ids are restricted, free text is not).
  const esc = (v) => String(v).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);

  const map = L.map("map", { zoomSnap: 0.25, doubleClickZoom: false, preferCanvas: false });
  map.setView([0, 0], 2);
  const areaLayer = L.layerGroup().addTo(map);
  const zoneLayer = L.layerGroup().addTo(map);
  const intentLayer = L.layerGroup().addTo(map);
  const pathLayer = L.layerGroup().addTo(map);
  const targetLayer = L.layerGroup().addTo(map);
  const uavLayer = L.layerGroup().addTo(map);
  const drawLayer = L.layerGroup().addTo(map);

  const C = window.fleetConsole = {
    map, state: { zones: { revision: -1, zones: [], active: [] }, uavs: {}, alerts: [] },
    hello: null, clockOffset: 0, replayT: null, moves: [], recordMoves: false,
    markers: {}, paths: {}, intents: {}, replies: [], selected: null, fitted: false,
  };
  C.now = () => (C.replayT !== null ? C.replayT : Date.now() / 1000 + C.clockOffset);

  // --- the connection -------------------------------------------------------------------
  let ws = null;
  function connect() {
    ws = new WebSocket(`ws://${location.host}/ws`);
    C.ws = ws;
    ws.onopen = () => { $("#conn").textContent = "connected"; $("#conn").className = "conn-up"; };
    ws.onclose = () => {
      $("#conn").textContent = "disconnected"; $("#conn").className = "conn-down";
      setTimeout(connect, 2000);
    };
    ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  }
  function send(msg) { if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); }

  function onMessage(msg) {
    if (msg.type === "hello") return onHello(msg);
    if (msg.type === "state") return onState(msg);
    if (msg.type === "update") return onUpdate(msg);
    if (msg.type === "reply") return onReply(msg);
    if (msg.type === "error") return showReply("rejected", `error: ${msg.message}`);
  }

  function onHello(msg) {
    C.hello = msg;
    $("#title").textContent = `fleet ${msg.fleet} — ${msg.mode}`;
    if (msg.tiles) L.tileLayer(msg.tiles, { maxZoom: 20 }).addTo(map);
    if (msg.mode === "replay") {
      $("#replay-bar").hidden = false;
      $("#tools").hidden = true;
      const s = $("#slider");
      s.min = msg.replay.start; s.max = msg.replay.end; s.value = msg.replay.start;
      C.replayT = msg.replay.start;
      s.oninput = () => { C.replayT = Number(s.value); send({ type: "seek", t: C.replayT }); };
    }
  }

  function onState(msg) {
    if (C.hello && C.hello.mode === "live") C.clockOffset = msg.now - Date.now() / 1000;
    if (C.replayT !== null) C.replayT = msg.now;
    C.state = { zones: msg.zones, uavs: msg.uavs, alerts: msg.alerts, area: msg.area };
    if (msg.area) drawArea(msg.area);
    drawZones();
    for (const id of Object.keys(C.markers)) if (!(id in msg.uavs)) removeUav(id);
    for (const u of Object.values(msg.uavs)) drawUav(u);
    drawAlerts();
    drawUavTable();
    if (!C.fitted) C.fitFleet();
    C.stateSeq = (C.stateSeq || 0) + 1;
  }

  function onUpdate(msg) {
    C.clockOffset = msg.now - Date.now() / 1000;
    if (msg.area) { C.state.area = msg.area; drawArea(msg.area); }
    if (msg.zones) { C.state.zones = msg.zones; drawZones(); }
    for (const [id, u] of Object.entries(msg.uavs)) { C.state.uavs[id] = u; drawUav(u); }
    // an alert already in the full state this page got (taken before the update was sent)
    // is not added twice: alerts carry an increasing seq
    const last = C.state.alerts.reduce((m, a) => Math.max(m, a.seq || 0), 0);
    const fresh = msg.alerts.filter((a) => !(a.seq <= last));
    if (fresh.length) { C.state.alerts = C.state.alerts.concat(fresh).slice(-50); drawAlerts(); }
    if (TABLE_HZ > 0) C.tableDirty = true; else drawUavTable();
    if (!C.fitted) C.fitFleet();
  }
  // The UAV table and panel are redrawn at most TABLE_HZ times a second (markers move on every
  // batch); `?table_hz=0` in the URL redraws them on every batch (the benchmark's baseline).
  if (TABLE_HZ > 0) {
    setInterval(() => { if (C.tableDirty) { C.tableDirty = false; drawUavTable(); } }, 1000 / TABLE_HZ);
  }

  // --- the operating area and the zones ------------------------------------------------
  function drawArea(area) {
    areaLayer.clearLayers();
    L.circle(ll(area.origin), { radius: area.radius_m, className: "area", color: "#57606a",
      weight: 1, fill: false, dashArray: "6 4", interactive: false }).addTo(areaLayer);
  }

  const fmtTime = (iso) => (iso ? iso.replace("T", " ").replace(/\.\d+/, "").replace("+00:00", "Z") : "");
  function zoneTiming(z) {
    const v = z.validity, now = C.now();
    if (v && v.start && Date.parse(v.start) / 1000 > now)
      return { kind: "future", text: `starts in ${countdown(Date.parse(v.start) / 1000 - now)}` };
    if (v && v.end && Date.parse(v.end) / 1000 <= now) return { kind: "expired", text: "expired" };
    return { kind: "active", text: v && v.end ? `until ${fmtTime(v.end)}` : "" };
  }
  function countdown(s) {
    s = Math.max(0, Math.round(s));
    const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), r = s % 60;
    return (h ? `${h}h ` : "") + (h || m ? `${m}m ` : "") + `${r}s`;
  }
  const band = (z) => `${z.lower.value}–${z.upper.value} ${z.upper.unit} ${z.upper.reference}`;

  function drawZones() {
    zoneLayer.clearLayers();
    const zs = C.state.zones;
    $("#revision").textContent = `(revision ${zs.revision})`;
    const list = $("#zones");
    list.innerHTML = "";
    for (const z of zs.zones) {
      const t = zoneTiming(z);
      const style = t.kind === "active"
        ? { color: "#cf222e", fillColor: "#ff8182", fillOpacity: 0.35, weight: 1.5 }
        : { color: t.kind === "future" ? "#bf8700" : "#8c959f", fillOpacity: 0.08, weight: 2, dashArray: "6 5" };
      style.className = `zone zone-${t.kind}`;
      const shape = z.geometry.type === "Circle"
        ? L.circle(ll(z.geometry.center), { radius: z.geometry.radius_m, ...style })
        : L.polygon(z.geometry.coordinates.map((ring) => ring.slice(0, -1).map(ll)), style);
      shape.bindTooltip(esc(`${z.id} · ${band(z)}${t.text ? " · " + t.text : ""}`),
        { permanent: true, direction: "center", className: "zone-tip" });
      shape.zoneId = z.id;
      shape.addTo(zoneLayer);
      const li = document.createElement("li");
      li.className = t.kind; li.dataset.zone = z.id;
      li.innerHTML = `<span><b>${esc(z.id)}</b> ${esc(band(z))} <span class="timing">${t.text}</span></span>`;
      if (!C.hello || C.hello.mode === "live") {
        const b = document.createElement("button");
        b.textContent = "remove"; b.className = "remove"; b.dataset.zone = z.id;
        b.onclick = () => sendEdit([{ op: "remove", zone_id: z.id }], `remove ${z.id}`);
        li.appendChild(b);
      }
      list.appendChild(li);
    }
  }
  setInterval(() => {  // countdowns, validity, lost-link and highlight fading follow the clock
    if (C.state.zones.zones.some((z) => z.validity)) drawZones();
    for (const u of Object.values(C.state.uavs)) drawUav(u, true);
    drawUavTable();
  }, 1000);

  // --- UAVs: marker, path (recomputed legs highlighted), targets ----------------------------
  function uavState(u) {
    const t = u.telemetry;
    if (!t) return "no telemetry";
    if (C.now() - t.time > LOST_LINK_S && u.last_event !== "mission_complete") return "lost-link";
    if (u.last_event === "mission_complete" || t.state === "landed") return "landed";
    return t.state === "holding" ? "holding" : (t.state === "idle" ? "idle" : "flying");
  }

  function drawUav(u, tick) {
    const t = u.telemetry;
    if (t) {
      let m = C.markers[u.id];
      const icon = () => L.divIcon({ className: "uav-marker", iconSize: [18, 18], iconAnchor: [9, 9],
        html: `<div class="uav-icon">&#x27A4;</div><span class="uav-label">${u.id}</span>` });
      if (!m) {
        m = C.markers[u.id] = L.marker(ll(t.position), { icon: icon(), keyboard: false }).addTo(uavLayer);
        m.on("click", () => select(u.id));
      }
      if (!tick && (m.seq !== t.seq)) {
        m.setLatLng(ll(t.position));
        m.seq = t.seq;
        if (C.recordMoves) C.moves.push([u.id, t.seq, t.time, Date.now() / 1000]);
      }
      const el = m.getElement();
      if (el) {
        el.dataset.uav = u.id;
        el.className = el.className.replace(/ (flying|holding|lost-link|landed|idle|incursion)\b/g, "") +
          " " + uavState(u) + (u.inside && u.inside.length ? " incursion" : "");
        const arrow = el.firstChild;
        const deg = t.heading_deg === null ? 0 : t.heading_deg - 90;  // the glyph points east
        arrow.style.transform = `rotate(${deg}deg)`;
      }
    }
    drawPath(u);
    drawIntent(u);
  }

  function removeUav(id) {
    if (C.markers[id]) { uavLayer.removeLayer(C.markers[id]); delete C.markers[id]; }
    if (C.paths[id]) { pathLayer.removeLayer(C.paths[id].group); delete C.paths[id]; }
    if (C.intents[id]) { intentLayer.removeLayer(C.intents[id].group); delete C.intents[id]; }
  }

  // --- intents (docs/separation.md): the 4-D intent dashed, its hovers as rings ------------
  // grey: no conflict; purple: conflicts resolved (level, delay, re-route, hold...); red: left
  function separationText(i) {
    if (!i) return "–";
    const r = i.resolution;
    if (!r.against.length) return "no conflict";
    const how = r.remaining.length ? `unresolved with ${r.remaining.join(", ")}` : `resolved by ${r.method}`;
    return `conflict with ${r.against.join(", ")}, ${how}` + (r.delay_s > 0 ? `, waits ${r.delay_s.toFixed(0)} s` : "");
  }

  function drawIntent(u) {
    const i = u.intent;
    const old = C.intents[u.id];
    if (old && i && old.rev === i.path_revision) return;
    if (old) { intentLayer.removeLayer(old.group); delete C.intents[u.id]; }
    if (!i) return;
    const r = i.resolution;
    const status = r.remaining.length ? "unresolved" : (r.against.length ? "resolved" : "clear");
    const color = { unresolved: "#cf222e", resolved: "#8250df", clear: "#57606a" }[status];
    const group = L.layerGroup();
    L.polyline(i.vertices.map(ll), { className: `intent intent-${status}`, color, weight: 2,
      dashArray: "6 6", opacity: 0.85 })
      .bindTooltip(esc(`${u.id} intent: ${separationText(i)}`), { sticky: true }).addTo(group);
    for (const h of i.holds) {
      L.circleMarker(ll(h), { radius: 7, color, weight: 2, fill: false, className: "intent-hold" })
        .bindTooltip(esc(`${u.id} hovers ${h[2].toFixed(0)} s`)).addTo(group);
    }
    group.addTo(intentLayer);
    C.intents[u.id] = { group, rev: i.path_revision, status };
  }

  function drawPath(u) {
    const p = u.path;
    const old = C.paths[u.id];
    const highlight = !!(p && !p.full_plan && p.recomputed.length && C.now() - p.received_at < HIGHLIGHT_S);
    const done = u.done.join(",");
    if (old && p && old.rev === p.path_revision && old.highlight === highlight && old.done === done) return;
    if (old) pathLayer.removeLayer(old.group);
    if (!p) return;
    const group = L.layerGroup();
    p.legs.forEach((leg, i) => {
      const recomputed = highlight && p.recomputed.includes(i);
      const cls = recomputed ? "leg leg-recomputed" : (highlight ? "leg leg-kept" : "leg");
      L.polyline(leg.map(ll), { className: cls, weight: recomputed ? 5 : 2,
        color: recomputed ? "#fb8500" : "#1f6feb", opacity: recomputed ? 0.95 : 0.7 })
        .addTo(group);
    });
    if (p.escape) L.polyline(p.escape.map(ll), { className: "leg leg-escape", color: "#cf222e",
      dashArray: "4 4", weight: 3 }).addTo(group);
    for (const [tid, tg] of Object.entries(u.targets)) {
      L.circleMarker(ll(tg.position), { radius: 5, weight: 1.5, color: "#0a3069",
        fillColor: tg.done ? "#2da44e" : "#ffffff", fillOpacity: 1,
        className: tg.done ? "target target-done" : "target" })
        .bindTooltip(esc(`${tid}${tg.done ? " ✓" : ""}`), { permanent: true, direction: "right",
          offset: [5, 0], className: "target-tip" })
        .addTo(group);
    }
    group.addTo(pathLayer);
    C.paths[u.id] = { group, rev: p.path_revision, highlight, done };
  }

  function drawUavTable() {
    const body = $("#uavs tbody");
    body.innerHTML = "";
    for (const u of Object.values(C.state.uavs)) {
      const tr = document.createElement("tr");
      tr.dataset.uav = u.id;
      if (u.id === C.selected) tr.className = "selected";
      const total = Object.keys(u.targets).length;
      const done = Object.values(u.targets).filter((t) => t.done).length;
      tr.innerHTML = `<td>${esc(u.id)}</td><td class="state">${uavState(u)}</td>` +
        `<td>${done}/${total}</td><td>${u.repairs}</td>`;
      tr.onclick = () => select(u.id);
      body.appendChild(tr);
    }
    drawPanel();
  }

  function select(id) { C.selected = id; drawUavTable(); }

  function drawPanel() {
    const panel = $("#uav-panel");
    const u = C.state.uavs[C.selected];
    if (!u) { panel.hidden = true; return; }
    panel.hidden = false;
    const t = u.telemetry || {}, p = u.path || {};
    const age = u.telemetry ? `${(C.now() - t.time).toFixed(1)} s` : "–";
    const lat = u.repair_ms.map((x) => x.toFixed(1)).join(", ") || "–";
    const alloc = u.allocation ? esc(`${u.allocation.state}, targets ${u.allocation.targets.join(" ") || "–"}`) : "–";
    panel.innerHTML = `<b>${u.id}</b> · ${uavState(u)}<br>` +
      `mission ${esc(t.mission_id || p.mission_id || "–")} · next ${esc(t.next_target || "–")}<br>` +
      `path revision ${p.path_revision || "–"} (map ${p.map_revision ?? "–"}), ` +
      `${p.legs ? p.legs.length : 0} legs, ${p.length_m ? p.length_m.toFixed(0) : 0} m<br>` +
      `repairs ${u.repairs}, compute ms: ${lat}<br>` +
      `alt ${t.alt_m !== undefined ? t.alt_m.toFixed(0) : "–"} m, ` +
      `speed ${t.speed_m_s !== undefined ? t.speed_m_s.toFixed(1) : "–"} m/s, ` +
      `telemetry age <span class="age">${age}</span><br>allocation: ${alloc}<br>` +
      `map lease <span class="lease">${esc(t.map_lease || "–")}</span>` +
      (t.hold_reason ? ` · hold: <span class="hold-reason">${esc(t.hold_reason)}</span>` : "") +
      `<br>separation: <span class="separation">${esc(separationText(u.intent))}</span>` +
      (u.intent ? ` · priority ${u.intent.priority}` : "") +
      (t.waiting_for_separation ? ` · <span class="waiting">waiting for separation</span>` : "") +
      (u.inside && u.inside.length ? `<br><span class="inside">inside ${esc(u.inside.join(", "))}</span>` : "");
  }

  function drawAlerts() {
    const list = $("#alerts");
    list.innerHTML = "";
    for (const a of C.state.alerts.slice().reverse()) {
      const li = document.createElement("li");
      li.className = a.level;
      li.dataset.kind = a.kind || "";
      li.textContent = `${new Date(a.at * 1000).toISOString().slice(11, 19)} ${a.text}`;
      list.appendChild(li);
    }
  }

  C.fitFleet = function () {
    const b = L.latLngBounds([]);
    for (const u of Object.values(C.state.uavs)) {
      if (u.telemetry) b.extend(ll(u.telemetry.position));
      if (u.path) for (const leg of u.path.legs) for (const w of leg) b.extend(ll(w));
    }
    if (!b.isValid()) {
      if (C.state.area) { map.setView(ll(C.state.area.origin), 13); }
      return;
    }
    C.fitted = true;
    map.fitBounds(b.pad(0.15));
  };
  $("#fit").onclick = () => C.fitFleet();

  // --- drawing zones and sending edits --------------------------------------------------
  let tool = null, points = [];
  function setTool(name) {
    tool = name; points = []; drawLayer.clearLayers();
    document.querySelectorAll("[data-tool]").forEach((b) => b.classList.toggle("active", b.dataset.tool === name));
    $("#finish").disabled = name !== "polygon";
    $("#cancel").disabled = !name;
    $("#hint").textContent = { polygon: "click the corners, then finish", rect: "click two opposite corners",
      circle: "click the centre, then a point on the edge" }[name] || "pick a tool, then click on the map";
  }
  document.querySelectorAll("[data-tool]").forEach((b) => { b.onclick = () => setTool(b.dataset.tool); });
  $("#cancel").onclick = () => setTool(null);
  $("#finish").onclick = () => {
    if (tool !== "polygon" || points.length < 3) { $("#hint").textContent = "a polygon needs 3 corners"; return; }
    const ring = points.map(lonlat); ring.push(ring[0]);
    submitZone({ type: "Polygon", coordinates: [ring] }, L.polygon(points));
  };
  map.on("click", (e) => {
    if (!tool) return;
    points.push(e.latlng);
    drawLayer.clearLayers();
    L.polyline(points, { color: "#1f6feb", dashArray: "3 3", className: "draft" }).addTo(drawLayer);
    points.forEach((p) => L.circleMarker(p, { radius: 3, className: "draft" }).addTo(drawLayer));
    if (tool === "rect" && points.length === 2) {
      const b = L.latLngBounds(points);
      const ring = [b.getSouthWest(), b.getSouthEast(), b.getNorthEast(), b.getNorthWest()].map(lonlat);
      ring.push(ring[0]);
      submitZone({ type: "Polygon", coordinates: [ring] }, L.rectangle(b));
    } else if (tool === "circle" && points.length === 2) {
      const r = map.distance(points[0], points[1]);
      submitZone({ type: "Circle", center: lonlat(points[0]), radius_m: r }, L.circle(points[0], { radius: r }));
    }
  });

  function numberOr(sel, dflt) { const v = $(sel).value.trim(); return v === "" ? dflt : Number(v); }
  let requestSeq = 0, zoneSeq = 0;
  function submitZone(geometry, shape) {
    const id = $("#zone-id").value.trim() || `op${Date.now() % 100000}-${++zoneSeq}`;
    const zone = { id, name: id, geometry,
      lower: { value: numberOr("#zone-floor", 0) }, upper: { value: numberOr("#zone-ceiling", 10000) } };
    const start = $("#zone-start").value.trim(), end = $("#zone-end").value.trim();
    if (start || end) zone.validity = { start: start || null, end: end || null };
    drawLayer.clearLayers();
    shape.setStyle({ color: "#1f6feb", dashArray: "2 4", className: "pending" });
    shape.addTo(drawLayer);
    C.pendingShape = shape;
    points = [];
    sendEdit([{ op: "add", zone }], `add ${id}`);
  }

  function sendEdit(ops, what) {
    const request_id = `p${Date.now()}-${++requestSeq}`;
    C.lastRequest = { request_id, what };
    showReply("pending", `${what}: sent (request ${request_id})`);
    send({ type: "edit", request_id, ops });
  }

  // --- importing a zone file: the file input, or a file dropped on the map -------------
  function importFile(file) {
    file.text().then((text) => {
      const request_id = `p${Date.now()}-${++requestSeq}`;
      C.lastRequest = { request_id, what: `import ${file.name}` };
      showReply("pending", `import ${file.name}: sent (request ${request_id})`);
      send({ type: "import", request_id, name: file.name, text });
    });
  }
  // --- a fleet mission file, submitted to the coordinator (as `fleet mission submit`) ----
  function submitMission(file) {
    file.text().then((text) => {
      const request_id = `p${Date.now()}-${++requestSeq}`;
      C.lastRequest = { request_id, what: `mission ${file.name}` };
      showReply("pending", `mission ${file.name}: sent (request ${request_id})`);
      send({ type: "mission", request_id, name: file.name, text });
    });
  }
  $("#mission-file").onchange = (e) => { if (e.target.files.length) submitMission(e.target.files[0]); e.target.value = ""; };
  $("#import-file").onchange = (e) => { if (e.target.files.length) importFile(e.target.files[0]); e.target.value = ""; };
  const mapEl = $("#map");
  mapEl.addEventListener("dragover", (e) => e.preventDefault());
  mapEl.addEventListener("drop", (e) => {
    e.preventDefault();
    if (e.dataTransfer && e.dataTransfer.files.length) importFile(e.dataTransfer.files[0]);
  });

  function showReply(kind, text) {
    const r = $("#reply");
    r.className = kind; r.textContent = text; r.dataset.state = kind;
  }

  function onReply(msg) {
    C.replies.push(msg);
    const what = C.lastRequest && C.lastRequest.request_id === msg.request_id ? C.lastRequest.what : "edit";
    $("#reply").dataset.requestId = msg.request_id;
    const shape = C.pendingShape;
    if (msg.accepted && msg.mission) {
      const m = msg.mission;
      showReply("accepted", `${what}: mission ${m.mission_id} accepted (allocation ${msg.revision})` +
        (m.message ? ` ${m.message}` : ""));
    } else if (msg.accepted) {
      const n = msg.imported ? ` (${msg.imported.zones} zones, ${msg.imported.format})` : "";
      showReply("accepted", `${what}${n}: accepted at revision ${msg.revision}`);
      drawLayer.clearLayers();
    } else {
      const rj = msg.rejection || { code: "?", message: "" };
      showReply("rejected", `${what}: rejected (${rj.code}): ${rj.message}`);
      if (shape) {
        shape.setStyle({ color: "#cf222e", dashArray: "2 3", fillOpacity: 0.05 });
        shape.bindTooltip(esc(`${rj.code}: ${rj.message}`), { permanent: true, className: "zone-tip" }).openTooltip();
      }
    }
    C.pendingShape = null;
  }

  connect();
})();
