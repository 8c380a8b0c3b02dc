/* The draw page: pen and eraser strokes on the canvas, Save sends them; the walk-through player for --from-views. */
var strokes = [], current = null, tool = "pen", frames = [], shown = 0, timer = null;
var widths = {pen: 4, eraser: 24};
var canvas = document.getElementById("ink"), ctx = canvas.getContext("2d");
function redraw() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  strokes.forEach(function (s) {
    ctx.globalCompositeOperation = s.tool === "pen" ? "source-over" : "destination-out";
    ctx.strokeStyle = "rgb(30,30,30)"; ctx.fillStyle = "rgb(30,30,30)";
    ctx.lineWidth = s.width; ctx.lineCap = "round"; ctx.lineJoin = "round";
    ctx.beginPath();
    if (s.points.length === 1) {
      ctx.arc(s.points[0][0], s.points[0][1], Math.max(1, Math.floor(s.width / 2)), 0, 2 * Math.PI); ctx.fill();
    } else {
      ctx.moveTo(s.points[0][0], s.points[0][1]);
      s.points.slice(1).forEach(function (p) { ctx.lineTo(p[0], p[1]); });
      ctx.stroke();
    }
  });
  ctx.globalCompositeOperation = "source-over";
}
function at(e) {
  var r = canvas.getBoundingClientRect();
  return [Math.round((e.clientX - r.left) * canvas.width / r.width * 10) / 10,
          Math.round((e.clientY - r.top) * canvas.height / r.height * 10) / 10];
}
canvas.addEventListener("pointerdown", function (e) {
  canvas.setPointerCapture(e.pointerId);
  current = {tool: tool, width: widths[tool], points: [at(e)]}; strokes.push(current); redraw();
});
canvas.addEventListener("pointermove", function (e) { if (current) { current.points.push(at(e)); redraw(); } });
function end() { current = null; }
canvas.addEventListener("pointerup", end); canvas.addEventListener("pointercancel", end);
function pick(t) {
  tool = t;
  document.getElementById("pen").className = t === "pen" ? "on" : "";
  document.getElementById("eraser").className = t === "eraser" ? "on" : "";
}
document.getElementById("pen").onclick = function () { pick("pen"); };
document.getElementById("eraser").onclick = function () { pick("eraser"); };
document.getElementById("undo").onclick = function () { strokes.pop(); redraw(); };
document.getElementById("clear").onclick = function () { strokes = []; redraw(); };
document.getElementById("save").onclick = function () {
  var status = document.getElementById("status");
  status.textContent = "saving...";
  fetch("/api/save", {method: "POST", headers: {"Content-Type": "application/json"},
                      body: JSON.stringify({strokes: strokes})}).then(function (r) {
    return r.json().then(function (body) { return {ok: r.ok, body: body}; });
  }).then(function (res) {
    if (!res.ok) {
      var d = res.body.detail;
      status.textContent = "not saved: " + (typeof d === "string" ? d : JSON.stringify(d));
      return;
    }
    status.textContent = "saved " + res.body.stored + " (" + strokes.length + " strokes)";
    document.getElementById("stored").src = "/stored.png?" + Date.now();
    document.getElementById("result").hidden = false;
  });
};
function showFrame(i) {
  if (!frames.length) return;
  shown = Math.max(0, Math.min(frames.length - 1, i));
  document.getElementById("depth").src = "data:image/png;base64," + frames[shown].depth;
  var rgb = document.getElementById("rgb");
  if (frames[shown].rgb) { rgb.src = "data:image/png;base64," + frames[shown].rgb; rgb.hidden = false; }
  else { rgb.hidden = true; }
  document.getElementById("slider").value = shown;
  document.getElementById("frame").textContent = "step " + shown + " of " + (frames.length - 1);
}
document.getElementById("prev").onclick = function () { showFrame(shown - 1); };
document.getElementById("next").onclick = function () { showFrame(shown + 1); };
document.getElementById("slider").oninput = function (e) { showFrame(parseInt(e.target.value, 10)); };
document.getElementById("playb").onclick = function () {
  if (timer) { clearInterval(timer); timer = null; return; }
  if (shown >= frames.length - 1) showFrame(0);
  timer = setInterval(function () {
    if (shown >= frames.length - 1) { clearInterval(timer); timer = null; } else { showFrame(shown + 1); }
  }, 200);
};
fetch("/api/info").then(function (r) { return r.json(); }).then(function (info) {
  document.getElementById("episode").textContent = info.episode_id + " (" + info.split + ")";
  var how = document.getElementById("how");
  if (info.mode === "layout") {
    document.getElementById("reference").src = "/reference.png";
    document.getElementById("layout").hidden = false;
    how.textContent = "Copy the rooms and walls the route passes through, by hand, onto the paper on the right.";
  } else {
    document.getElementById("views").hidden = false;
    how.textContent = "Watch the walk from start to goal, then draw the rooms and walls you passed, as you " +
      "remember them, with the start facing up.";
    fetch("/api/frames").then(function (r) { return r.json(); }).then(function (f) {
      frames = f; document.getElementById("slider").max = f.length - 1; showFrame(0);
    });
  }
  document.body.dataset.ready = "1";
});
