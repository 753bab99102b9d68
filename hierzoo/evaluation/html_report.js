// hierzoo report: draws the inlined figures and the traced episodes (html_report.py).
"use strict";
(function () {
  for (const div of document.querySelectorAll("div.fig")) {
    const fig = JSON.parse(div.dataset.figure);
    Plotly.newPlot(div, fig.data, fig.layout, {responsive: true, displaylogo: false});
  }
  const episodes = JSON.parse(document.getElementById("hz-episodes").textContent);
  const root = document.getElementById("episodes");
  const MARKS = {accept: ["circle", "action"], veto: ["x", "veto"], replace: ["diamond", "replacement"]};
  const COLOURS = ["#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

  const esc = (v) => String(v).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);

  function rhoColour(rho) {  // green below 0.8, yellow to red up to 1, dark red beyond
    if (rho === null || rho === undefined) return "#999";
    const t = Math.max(0, Math.min(1, (rho - 0.5) / 0.5));
    const r = Math.round(255 * Math.min(1, 2 * t)), g = Math.round(200 * Math.min(1, 2 - 2 * t));
    return rho > 1 ? "#7a0000" : `rgb(${r},${g},40)`;
  }

  function timeline(ep, div) {
    const data = [];
    ep.runs.forEach((run, r) => {
      const x = run.max_rho.map((_, i) => i), colour = COLOURS[r % COLOURS.length];
      data.push({x, y: run.max_rho, name: run.controller, mode: "lines", legendgroup: run.controller,
                 line: {color: colour}});
      for (const [decision, [symbol, label]] of Object.entries(MARKS)) {
        const idx = x.filter((i) => run.decision[i] === decision &&
                                    (decision !== "accept" || run.kind[i] !== "do_nothing"));
        if (!idx.length) continue;
        data.push({x: idx, y: idx.map((i) => run.max_rho[i] ?? 1.0), mode: "markers",
                   marker: {symbol, color: colour, size: decision === "accept" ? 7 : 10,
                            line: {color: "#000", width: decision === "accept" ? 0 : 1}}, legendgroup: run.controller,
                   name: `${run.controller}: ${label}`, text: idx.map((i) => run.kind[i]),
                   hovertemplate: `${label} step %{x}: %{text}<extra>${run.controller}</extra>`});
      }
    });
    const layout = {title: "max ρ after each step (markers: actions, vetoes, replacements)",
                    height: 320, xaxis: {title: "step"}, yaxis: {title: "max ρ"},
                    shapes: [{type: "line", x0: 0, x1: 0, yref: "paper", y0: 0, y1: 1,
                              line: {color: "#444", dash: "dot"}}]};
    Plotly.newPlot(div, data, layout, {responsive: true, displaylogo: false});
  }

  function gridFigure(ep, run, step) {
    const t = Math.min(step, run.steps);
    let rho = run.rho[t], status = run.status[t], over = false;
    if (rho === null) { over = true; rho = run.rho[t - 1]; status = run.status[t - 1]; }
    const pos = ep.layout, data = [], seen = {};
    const xs = pos.map((p) => p[0]), ys = pos.map((p) => p[1]);
    const extent = Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys)) || 1;
    ep.line_names.forEach((name, l) => {
      const a = pos[ep.line_or[l]], b = pos[ep.line_ex[l]];
      const key = [ep.line_or[l], ep.line_ex[l]].sort().join("-");
      const k = (seen[key] = (seen[key] ?? -1) + 1);  // parallel lines drawn apart
      const dx = b[0] - a[0], dy = b[1] - a[1], len = Math.hypot(dx, dy) || 1;
      const off = 0.012 * extent * k, ox = -dy / len * off, oy = dx / len * off;
      const on = status[l] === 1, out = l === ep.outage_line;
      data.push({x: [a[0] + ox, b[0] + ox], y: [a[1] + oy, b[1] + oy], mode: "lines",
                 line: {color: on ? rhoColour(rho[l]) : "#999", width: on ? 4 : 2,
                        dash: on ? "solid" : "dot"},
                 hoverinfo: "text", showlegend: false,
                 text: `line ${l} ${name}: ρ ${rho[l].toFixed(3)}` + (on ? "" : " (out)") +
                       (out ? " — the scenario's outage" : "") +
                       (run.overflow[t] && run.overflow[t][l] ? `, overflow ${run.overflow[t][l]} steps` : "")});
    });
    const acting = new Set(run.acting[t] || []);
    data.push({x: pos.map((p) => p[0]), y: pos.map((p) => p[1]), mode: "markers+text",
               text: ep.sub_names.map((_, s) => String(s)), textposition: "middle center",
               marker: {size: pos.map((_, s) => acting.has(s) ? 22 : 14),
                        color: pos.map((_, s) => acting.has(s) ? "#ff7f0e" : "#fff"),
                        line: {color: "#333", width: 1.5}},
               hovertext: ep.sub_names.map((n, s) => `substation ${s} ${n}` + (acting.has(s) ? " (acting now)" : "")),
               hoverinfo: "text", showlegend: false});
    const o = ep.outage_line;
    if (o !== null && o >= 0) {
      const a = pos[ep.line_or[o]], b = pos[ep.line_ex[o]];
      data.push({x: [(a[0] + b[0]) / 2], y: [(a[1] + b[1]) / 2], mode: "text", text: [`outage L${o}`],
                 textfont: {color: "#000", size: 11}, hoverinfo: "skip", showlegend: false});
    }
    const maxRho = Math.max(...rho.filter((r, l) => status[l] === 1));
    const title = `${run.controller} — step ${t}` + (over ? " (game over)" :
                  `, max ρ ${maxRho.toFixed(3)}`) + (step > run.steps ? ` (ended at ${run.steps})` : "");
    // title on the left: plotly's toolbar sits on the right and covered a centred title
    return {data, layout: {title: {text: title, x: 0.01, xanchor: "left"}, height: 420,
            margin: {l: 10, r: 10, t: 40, b: 10},
            xaxis: {visible: false}, yaxis: {visible: false, scaleanchor: "x"}, hovermode: "closest"}};
  }

  episodes.forEach((ep) => {
    const sec = document.createElement("section");
    sec.className = "episode";
    sec.id = ep.id;
    const longest = Math.max(...ep.runs.map((r) => r.steps));
    const ends = ep.runs.map((r) => `${r.controller}: ${r.failure_mode} after ${r.steps} steps` +
      (r.first_trip ? `, first trip line ${r.first_trip.line} (${r.first_trip.name}) at step ${r.first_trip.step}` : ""));
    // a lost episode opens where it was lost (the first trip of the run that ended first, else
    // its last step), not at step 0, so the reason is on screen without sliding
    const lost = ep.runs.filter((r) => r.failure_mode !== "time_limit")
      .sort((a, b) => a.steps - b.steps);
    const first = lost.length ? lost[0] : null;
    const start = first ? Math.max(0, first.first_trip ? first.first_trip.step : first.steps - 1) : 0;
    const why = first ? ` (opened where ${first.controller} lost the grid; slide to replay)` : "";
    sec.innerHTML = `<h3>${esc(ep.scenario)} episode ${esc(ep.episode)} (${esc(ep.grid)}, ${ep.outage_line === null ? "no locked outage" : "outage line " + esc(ep.outage_line)})</h3>
      <p>${esc(ends.join("; "))}</p><div class="timeline"></div>
      <label>step <input type="range" class="slider" min="0" max="${Number(longest)}" value="${start}">
      <span class="step-label">${start}</span><span class="hint">${esc(why)}</span></label><div class="cols"></div>`;
    root.appendChild(sec);
    const cols = sec.querySelector(".cols");
    const panes = ep.runs.map((run) => {
      const col = document.createElement("div");
      col.className = "col";
      col.innerHTML = `<div class="grid"></div><pre class="step-text"></pre>`;
      cols.appendChild(col);
      return {run, grid: col.querySelector(".grid"), text: col.querySelector(".step-text")};
    });
    const line = sec.querySelector(".timeline");
    timeline(ep, line);
    const slider = sec.querySelector(".slider"), label = sec.querySelector(".step-label");
    function show(step) {
      label.textContent = String(step);
      sec.dataset.step = String(step);
      for (const p of panes) {
        const fig = gridFigure(ep, p.run, step);
        Plotly.react(p.grid, fig.data, fig.layout, {displaylogo: false});
        const t = Math.min(step, p.run.steps);
        p.text.textContent = `${p.run.controller}, step ${t}\n` + p.run.text[t];
      }
      Plotly.relayout(line, {"shapes[0].x0": step, "shapes[0].x1": step});
    }
    slider.addEventListener("input", () => show(Number(slider.value)));
    show(start);
  });
})();
