/* The play page: shows the step the server holds, sends a key press as an action, the summary of an ended episode. */
var waiting = false, shown = null;
function send(action) {
  if (!waiting) return;
  waiting = false;
  fetch("/api/action", {method: "POST", headers: {"Content-Type": "application/json"},
                        body: JSON.stringify({action: action})}).then(refresh);
}
function refresh() {
  fetch("/api/state").then(function (r) { return r.json(); }).then(function (s) {
    var status = document.getElementById("status"), summary = document.getElementById("summary");
    if (s.last && shown !== s.last.episode_id) {
      shown = s.last.episode_id;
      summary.innerHTML = "";
      var h = document.createElement("h2");
      h.textContent = "episode " + s.last.episode_id + ": " + (s.last.success ? "success" : "failure") +
        ", SPL " + (100 * s.last.spl).toFixed(1) + " %, " + s.last.steps + " steps, " +
        s.last.dtg.toFixed(2) + " m from the goal";
      var img = document.createElement("img");
      img.src = s.last.picture; img.alt = "the path you walked over the true layout";
      summary.appendChild(h); summary.appendChild(img);
    }
    if (s.observation) {
      var o = s.observation;
      document.getElementById("sketch").src = "data:image/png;base64," + o.sketch;
      document.getElementById("depth").src = "data:image/png;base64," + o.depth;
      var rgb = document.getElementById("rgb");
      if (o.rgb) { rgb.src = "data:image/png;base64," + o.rgb; document.getElementById("rgbview").hidden = false; }
      status.textContent = "episode " + o.episode_id + ", step " + o.step + " of " + o.max_steps;
      waiting = !o.answered;
    } else {
      status.textContent = s.done ? "all episodes played: the results file is written" : "waiting...";
    }
  });
}
document.addEventListener("keydown", function (e) {
  var key = {"w": 1, "a": 2, "d": 3, " ": 0}[e.key.toLowerCase()];
  if (key !== undefined) { e.preventDefault(); send(key); }
});
[0, 1, 2, 3].forEach(function (a) { document.getElementById("b" + a).onclick = function () { send(a); }; });
setInterval(function () { if (!waiting) refresh(); }, 300);
refresh();
