// The study page: it only draws what the server sends and sends the keys and
// answers; the server owns the game and the order of the pages.
"use strict";
const pageEl = document.getElementById("page");
const gameEl = document.getElementById("game");
const statusEl = document.getElementById("status");
const beliefEl = document.getElementById("belief");
const canvas = document.getElementById("kitchen");
const ctx = canvas.getContext("2d");
const CELL = 48;
const KEYS = { ArrowUp: "up", ArrowDown: "down", ArrowLeft: "left", ArrowRight: "right", " ": "stay" };
const HUMAN = "#d03c3c";
let layout = null, colour = "#2a6fdb", playing = false, practice = false;

// a recruiting platform's id in the page's URL (?rid=...) goes to the server as is
// the visit's code, kept by the tab, resumes the visit after a reload
const rid = new URLSearchParams(location.search).get("rid");
const code = sessionStorage.getItem("visit");
const query = code ? `?code=${encodeURIComponent(code)}` : rid ? `?rid=${encodeURIComponent(rid)}` : "";
const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws` + query);
const send = (msg) => ws.send(JSON.stringify(msg));

function el(tag, text) { const e = document.createElement(tag); if (text) e.textContent = text; return e; }
function button(text, onclick) { const b = el("button", text); b.onclick = onclick; return b; }

const TEXT = {
  consent: "This study asks you to cook salads with an AI teammate in a small kitchen and to rate each teammate. We record your moves and answers under a random code, never your name. Press Continue if you agree to take part.",
  intro: "Practice: your chef is red. Use the arrow keys to move; moving into a station (lettuce, board, plate, counter, delivery) uses it; Space waits. Get lettuce, chop it on the board, put it on a plate and deliver it. Your teammate does not move yet.",
  instructions: "Well done. You will now play four tasks, each with a different AI teammate shown by its colour. You do not need to play optimally: play as you like.",
  task: "A new task with the teammate of this colour. First a practice round.",
  persona: "Describe the persona you will play in this round (at most 500 characters), then play it.",
  replay: "Play the persona you wrote for this round in task 1:",
  questionnaire: "How far do you agree with each statement about the teammate you just played with?",
  done: "Thank you: the study is complete. You can close this page.",
};

function showPage(msg) {
  playing = false;
  gameEl.hidden = true;
  pageEl.hidden = false;
  pageEl.replaceChildren();
  if (msg.colour) { colour = msg.colour; const c = el("div", "Teammate colour"); c.style.borderLeft = `1.5em solid ${colour}`; c.style.paddingLeft = "0.5em"; pageEl.append(c); }
  pageEl.append(el("p", TEXT[msg.page] || ""));
  if (msg.page === "consent" || msg.page === "instructions" || msg.page === "task") {
    pageEl.append(button("Continue", () => send({ type: "next" })));
  } else if (msg.page === "persona") {
    const t = el("textarea"); t.maxLength = 500; pageEl.append(t);
    pageEl.append(button("Start", () => { if (t.value.trim()) send({ type: "persona", text: t.value }); }));
  } else if (msg.page === "replay") {
    pageEl.append(el("blockquote", msg.persona));  // textContent: shown as text
    pageEl.append(button("Start", () => send({ type: "next" })));
  } else if (msg.page === "questionnaire") {
    const form = el("form");
    const items = [...msg.items, msg.attention];
    items.forEach((text, i) => {
      const d = el("div"); d.className = "item"; d.append(el("p", text));
      const s = el("div"); s.className = "scale";
      msg.scale.forEach((label, v) => {
        const l = el("label"); const r = el("input"); r.type = "radio"; r.name = `q${i}`; r.value = v + 1; r.required = true;
        l.append(r, " " + label); s.append(l);
      });
      d.append(s); form.append(d);
    });
    const submit = el("button", "Submit & Continue"); submit.type = "submit"; form.append(submit);
    form.onsubmit = (e) => {
      e.preventDefault();
      const vals = items.map((_, i) => Number(new FormData(form).get(`q${i}`)));
      send({ type: "answers", ratings: vals.slice(0, -1), attention: vals[vals.length - 1] });
    };
    pageEl.append(form);
  } else if (msg.page === "intro" || msg.page === "round") {
    layout = msg.layout;
    canvas.width = layout.width * CELL; canvas.height = layout.height * CELL;
    pageEl.hidden = true; gameEl.hidden = false; playing = true;
    practice = Boolean(msg.practice);
    beliefHistory = [];
    drawFrame(msg);
  }
}

function drawFrame(msg) {
  const f = msg.frame, w = layout.width;
  const items = {};
  layout.stations.forEach((cell, s) => { items[cell] = [f.st_item[s], f.st_progress[s]]; });
  for (let r = 0; r < layout.height; r++) for (let c = 0; c < w; c++) {
    ctx.fillStyle = layout.tile_colours[layout.tiles[r][c]];
    ctx.fillRect(c * CELL, r * CELL, CELL - 1, CELL - 1);
    const it = items[r * w + c];
    if (it && it[0]) drawItem(it[0], c, r, 0.3);
  }
  [colour, HUMAN].forEach((col, a) => {
    const r = Math.floor(f.pos[a] / w), c = f.pos[a] % w;
    ctx.fillStyle = col; ctx.beginPath();
    ctx.arc(c * CELL + CELL / 2, r * CELL + CELL / 2, CELL * 0.35, 0, 2 * Math.PI); ctx.fill();
    if (f.held[a]) drawItem(f.held[a], c, r, 0.18);
  });
  // one line, its parts apart by " · " (HTML collapses runs of spaces)
  statusEl.textContent = (practice ? "Practice round · " : "") + `Score ${msg.score}` +
    (msg.steps_left == null ? "" : ` · Steps left ${msg.steps_left}`);
  beliefEl.hidden = !msg.belief;
  if (msg.belief) drawBelief(msg.belief);
}

// demo mode: the teammate's belief about the participant (A, B, I): Beta mean, its
// 90% interval and the confidence, and the means over the round so far
const BELIEF_COLOURS = ["#1f77b4", "#2ca02c", "#d62728"];
let beliefHistory = [];
function drawBelief(b) {
  beliefHistory.push(b.mean);
  const rows = ["A", "B", "I"].map((d, i) =>
    `${d} ${b.mean[i].toFixed(2)} [${b.interval[i][0].toFixed(2)}, ${b.interval[i][1].toFixed(2)}] conf ${b.confidence[i].toFixed(2)}`);
  beliefEl.replaceChildren(el("div", "Teammate's belief about you\n" + rows.join("\n")));
  const c = document.createElement("canvas"); c.width = 240; c.height = 100;
  const g = c.getContext("2d"); g.strokeStyle = "#999"; g.strokeRect(0, 0, c.width, c.height);
  const n = Math.max(beliefHistory.length - 1, 1);
  BELIEF_COLOURS.forEach((col, d) => {
    g.strokeStyle = col; g.beginPath();
    beliefHistory.forEach((m, t) => { const x = t / n * c.width, y = (1 - m[d]) * c.height; t ? g.lineTo(x, y) : g.moveTo(x, y); });
    g.stroke();
  });
  beliefEl.append(c);
}

function drawItem(item, c, r, size) {
  ctx.fillStyle = layout.item_colours[item];
  ctx.fillRect(c * CELL + CELL * (0.5 - size), r * CELL + CELL * (0.5 - size), CELL * 2 * size, CELL * 2 * size);
}

document.addEventListener("keydown", (e) => {
  if (!playing || !(e.key in KEYS)) return;
  e.preventDefault();
  send({ type: "key", key: KEYS[e.key] });
});

ws.onmessage = (e) => {
  const msg = JSON.parse(e.data);
  if (msg.type === "page") {
    if (msg.page === "done") sessionStorage.removeItem("visit");
    else if (msg.code) sessionStorage.setItem("visit", msg.code);
    showPage(msg);
  } else if (msg.type === "frame") drawFrame(msg);
};
ws.onclose = (e) => {
  if (e.code === 1000) return;
  if (e.code === 1008) sessionStorage.removeItem("visit");  // refused: start anew
  playing = false; pageEl.hidden = false; gameEl.hidden = true;
  pageEl.replaceChildren(el("p", "The connection closed" + (e.code === 4000 ? " after a long pause." : ".") + " Reload to continue."));
};
