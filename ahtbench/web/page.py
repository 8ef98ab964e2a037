"""The page a participant plays on: consent, instructions, the kitchen on a canvas, the score.

Everything is in this one HTML string: the drawing code is our own canvas calls (no image,
font or script is fetched from anywhere), and the page talks only to the server it came from.
"""

from __future__ import annotations

import html

_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>ahtbench: cook with an AI partner</title>
<style>
body { font-family: system-ui, sans-serif; margin: 24px; color: #222; background: #fafafa; }
main { max-width: 760px; }
section { display: none; } section.shown { display: block; }
button { font-size: 16px; padding: 8px 18px; }
#hud { font-size: 20px; margin: 8px 0; display: flex; gap: 28px; }
#kitchen { border: 1px solid #999; background: #fff; }
.key { border: 1px solid #777; border-radius: 4px; padding: 0 6px; background: #eee; }
#status { color: #a33; min-height: 1.2em; }
</style></head>
<body><main>
<h1>Cook with an AI partner</h1>
<section id="consent" class="shown">
<h2>Before you start</h2>
<p>This is a study of how people and AI agents cook together in the game Overcooked
(study <b>__STUDY__</b>). You play a chef in a small kitchen; an AI agent plays the other chef.
Each game lasts __SECONDS__ seconds.</p>
<p><b>What is recorded:</b> every move of both chefs, how long you take to press each key,
the score, and a random participant id made for this browser. Nothing else: no name, no
address, no account. You may stop at any time by closing the page; an unfinished game is
kept apart and not scored.</p>
<h2>How to play</h2>
<ul>
<li>Move with the <span class="key">&uarr;</span> <span class="key">&darr;</span>
<span class="key">&larr;</span> <span class="key">&rarr;</span> arrow keys; a move first
turns you to face that way.</li>
<li>Press <span class="key">space</span> to pick up or put down what you face.</li>
<li>Recipe: put 3 onions in a pot; it cooks for 20 steps; take the soup with a plate and
bring it to the serving counter (green). Each soup scores 20 points for the team.</li>
<li>Your chef wears the <b>ring</b> and is labelled "you".</li>
</ul>
<p><label><input type="checkbox" id="agree"> I agree to take part and to the recording
described above.</label></p>
<button id="start" disabled>Start</button>
</section>
<section id="play">
<div id="hud"><span>Game <span id="game-no">1</span> of <span id="games">1</span></span>
<span>Score: <b id="score">0</b></span><span>Time left: <b id="time-left">0</b> s</span></div>
<div id="names"></div>
<canvas id="kitchen" width="320" height="256"></canvas>
<p id="status"></p>
</section>
<section id="end">
<h2>Game over</h2>
<p>Your team's score: <b id="final-score">0</b></p>
<p id="end-note"></p>
<button id="next">Next game</button>
</section>
<section id="finished">
<h2>Thank you!</h2>
<p>You have played every game of this study.</p>
</section>
</main>
<script>
"use strict";
const CELL = 64;
const KEYS = {ArrowUp: 0, ArrowDown: 1, ArrowRight: 2, ArrowLeft: 3, " ": 5};
const COUNTER = 1, ONION_PILE = 5, PLATE_PILE = 6, SERVING = 7, POT = 8;
const FACING = [[0, -1], [0, 1], [1, 0], [-1, 0]];
const COLORS = ["#2a6fdb", "#d6336c"];
const WATCH = __WATCH__;  // two agents play each other; the page only shows them
let ws = null, layout = null, seat = 0, tickMs = 150, steps = 400, participant = null;
try { participant = localStorage.getItem("ahtbench-participant"); } catch (e) {}

function show(id) {
  for (const s of document.querySelectorAll("section")) s.classList.toggle("shown", s.id === id);
}
function socketUrl() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  return proto + "://" + location.host + "/ws" + location.search;
}
function send(message) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(message)); }

function drawItem(ctx, item, x, y, r) {
  if (item === 1) { circle(ctx, x, y, r, "#f2c94c", "#9a7b14"); }
  else if (item === 2) { circle(ctx, x, y, r, "#ffffff", "#777"); }
  else if (item === 3) {
    circle(ctx, x, y, r, "#ffffff", "#777"); circle(ctx, x, y, r * 0.6, "#e8772e", null);
  }
}
function circle(ctx, x, y, r, fill, stroke) {
  ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI);
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke(); }
}
function label(ctx, text, x, y, color, size) {
  ctx.fillStyle = color; ctx.font = "bold " + size + "px sans-serif";
  ctx.textAlign = "center"; ctx.textBaseline = "middle"; ctx.fillText(text, x, y);
}
function drawCell(ctx, code, x0, y0) {
  const cx = x0 + CELL / 2, cy = y0 + CELL / 2;
  if (code === 0) { ctx.fillStyle = "#f4efe6"; ctx.fillRect(x0, y0, CELL, CELL); return; }
  ctx.fillStyle = "#b9a68c"; ctx.fillRect(x0, y0, CELL, CELL);
  ctx.strokeStyle = "#8c7a62"; ctx.lineWidth = 1;
  ctx.strokeRect(x0 + 0.5, y0 + 0.5, CELL - 1, CELL - 1);
  if (code > COUNTER && code < ONION_PILE) drawItem(ctx, code - COUNTER, cx, cy, 12);
  else if (code === ONION_PILE) {
    for (const [dx, dy] of [[-10, 6], [10, 6], [0, -8]]) {
      circle(ctx, cx + dx, cy + dy, 9, "#f2c94c", "#9a7b14");
    }
  } else if (code === PLATE_PILE) {
    for (const dy of [8, 2, -4]) circle(ctx, cx, cy + dy, 15, "#ffffff", "#777");
  } else if (code === SERVING) {
    ctx.fillStyle = "#5cb85c"; ctx.fillRect(x0 + 6, y0 + 6, CELL - 12, CELL - 12);
    label(ctx, "serve", cx, cy, "#fff", 13);
  } else if (code >= POT) {
    const status = code - POT;
    circle(ctx, cx, cy, 24, "#3c3c3c", "#111");
    if (status === 0) {
      circle(ctx, cx, cy, 17, "#e8772e", null); label(ctx, "ready", cx, cy, "#fff", 12);
    }
    else if (status <= 20) {
      circle(ctx, cx, cy, 17, "#c9692a", null);
      ctx.beginPath(); ctx.moveTo(cx, cy);
      ctx.arc(cx, cy, 21, -Math.PI / 2, -Math.PI / 2 + 2 * Math.PI * (20 - status) / 20);
      ctx.closePath(); ctx.fillStyle = "rgba(255,255,255,0.35)"; ctx.fill();
      label(ctx, String(status), cx, cy, "#fff", 16);
    } else {
      const onions = 23 - status;
      for (let i = 0; i < onions; i++) circle(ctx, cx - 10 + 10 * i, cy, 6, "#f2c94c", "#9a7b14");
    }
  }
}
function drawPlayer(ctx, p, index) {
  const x = (p.pos % layout.width) * CELL + CELL / 2;
  const y = Math.floor(p.pos / layout.width) * CELL + CELL / 2;
  const [dx, dy] = FACING[p.facing];
  ctx.beginPath();
  ctx.moveTo(x + dx * 27, y + dy * 27);
  ctx.lineTo(x + dy * 12 + dx * 12, y - dx * 12 + dy * 12);
  ctx.lineTo(x - dy * 12 + dx * 12, y + dx * 12 + dy * 12);
  ctx.closePath(); ctx.fillStyle = COLORS[index]; ctx.fill();
  circle(ctx, x, y, 17, COLORS[index], index === seat ? "#111" : null);
  if (index === seat) circle(ctx, x, y, 21, null, "#111");
  const name = WATCH ? ["A", "B"][index] : index === seat ? "you" : "AI";
  label(ctx, name, x, y - (p.held ? 9 : 0), "#fff", 11);
  if (p.held) drawItem(ctx, p.held, x + 11, y + 11, 8);
}
function draw(frame) {
  const canvas = document.getElementById("kitchen"), ctx = canvas.getContext("2d");
  for (let i = 0; i < frame.cells.length; i++) {
    drawCell(ctx, frame.cells[i], (i % layout.width) * CELL, Math.floor(i / layout.width) * CELL);
  }
  frame.players.forEach((p, i) => drawPlayer(ctx, p, i));
  document.getElementById("score").textContent = String(frame.score);
  const secondsLeft = (frame.steps - frame.t) * tickMs / 1000;
  document.getElementById("time-left").textContent = secondsLeft.toFixed(1);
  document.body.dataset.step = String(frame.t);
}
function connect() {
  ws = new WebSocket(socketUrl());
  ws.onopen = () => send({type: "start", participant: participant});
  ws.onmessage = (event) => {
    const m = JSON.parse(event.data);
    if (m.type === "game") {
      participant = m.participant;
      try { localStorage.setItem("ahtbench-participant", participant); } catch (e) {}
      layout = m.layout; seat = m.seat; tickMs = m.tick_ms; steps = m.steps;
      const canvas = document.getElementById("kitchen");
      canvas.width = layout.width * CELL; canvas.height = layout.height * CELL;
      document.getElementById("game-no").textContent = String(m.game);
      document.getElementById("games").textContent = String(m.games);
      document.getElementById("status").textContent = "Your partner is getting ready...";
      if (m.watch) {
        document.getElementById("names").textContent = "A: " + m.watch[0] + ", B: " + m.watch[1];
      }
      document.body.dataset.state = "playing";
      show("play");
    } else if (m.type === "frame") {
      if (m.t === 0) document.getElementById("status").textContent = "";
      draw(m);
    }
    else if (m.type === "end") {
      document.getElementById("final-score").textContent = String(m.score);
      document.getElementById("end-note").textContent = m.status === "complete" ? "" : m.reason;
      document.body.dataset.state = "ended"; document.body.dataset.game = String(m.game);
      show("end");
    } else if (m.type === "finished") {
      document.body.dataset.state = "finished"; show("finished");
    }
  };
  ws.onclose = () => {
    if (document.body.dataset.state === "playing") {
      document.getElementById("status").textContent = "The connection to the server was lost.";
    }
  };
}
document.getElementById("agree").addEventListener("change", (e) => {
  document.getElementById("start").disabled = !e.target.checked;
});
document.getElementById("start").addEventListener("click", () => { connect(); });
if (WATCH) { connect(); }
document.getElementById("next").addEventListener("click", () => {
  send({type: "start", participant: participant});
});
document.addEventListener("keydown", (e) => {
  if (WATCH || !(e.key in KEYS) || document.body.dataset.state !== "playing") return;
  e.preventDefault();
  send({type: "action", action: KEYS[e.key]});
});
</script>
</body></html>
"""


def render(study: str, tick_s: float, steps: int, watch: bool = False) -> str:
    """The page for one study (its name is shown; the game's length in seconds is stated);
    with `watch`, the page of `serve --watch`: no consent, no keys, it starts at once."""
    return (
        _PAGE.replace("__STUDY__", html.escape(study))
        .replace("__SECONDS__", f"{steps * tick_s:.0f}")
        .replace("__WATCH__", "true" if watch else "false")
    )
