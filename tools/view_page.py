"""The browser page of `eyehand view`: one HTML file with its script, filled with %-formatting
(poll_ms, success_px) and served at `/`."""

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>eyehand view</title>
<style>
body { font-family: sans-serif; background: #111; color: #ddd; margin: 12px; }
#wrap { display: flex; gap: 16px; align-items: flex-start; }
#frame { flex: 0 0 auto; max-width: 65vw; max-height: 90vh; background: #222; min-width: 200px; min-height: 200px; }
table { border-collapse: collapse; width: 420px; table-layout: fixed; } td { padding: 2px 8px; vertical-align: top; }
td:first-child { color: #888; width: 110px; }
#message { font-size: small; word-break: break-all; max-height: 7.5em; overflow: auto; display: block; }
.stale { color: #e90; } .bar { display: inline-block; height: 10px; vertical-align: middle; }
.pos { background: #2a2; } .neg { background: #d33; } .ok { color: #4d4; } .bad { color: #f66; }
</style></head>
<body>
<h3>eyehand view: rig <span id="rig">?</span>, camera <span id="camera">?</span></h3>
<div id="wrap">
<img id="frame" alt="waiting for frames" data-seq="0">
<table>
<tr><td>frame</td><td id="frame-seq">none</td></tr>
<tr><td>frame age</td><td id="frame-age">-</td></tr>
<tr><td>phase</td><td id="phase">no status</td></tr>
<tr><td>step</td><td id="step">-</td></tr>
<tr><td>robot</td><td id="robot">-</td></tr>
<tr><td>message</td><td><div id="message"></div></td></tr>
<tr><td>reward</td><td id="reward">none</td></tr>
<tr><td>reward mean</td><td id="reward-mean">-</td></tr>
<tr><td>reward bars</td><td id="reward-bars"></td></tr>
<tr><td>pixel error</td><td id="pixel-error">-</td></tr>
<tr><td>3D error</td><td id="error-3d">-</td></tr>
<tr><td>updated</td><td id="updated">never</td></tr>
</table></div>
<p><a href="/stream.mjpg" style="color:#8af">MJPEG stream</a> · <a href="/state.json" style="color:#8af">state.json</a></p>
<script>
const POLL_MS = %(poll_ms)d;
const $ = (id) => document.getElementById(id);
function fmt(v, d) { return (v >= 0 ? "+" : "") + v.toFixed(d); }
function ageText(el, a, stale) { el.classList.toggle("stale", a !== null && a > stale); }
const img = $("frame");
img.onload = () => { img.dataset.loaded = img.dataset.want; img.dataset.width = img.naturalWidth; };
async function poll() {
  try {
    const s = await (await fetch("/state.json", {cache: "no-store"})).json();
    $("rig").textContent = s.rig; $("camera").textContent = s.camera;
    if (s.frame) {
      $("frame-seq").textContent = s.frame.seq + " (" + s.frame.width + "x" + s.frame.height + ")";
      $("frame-age").textContent = s.frame.age_s.toFixed(2) + " s"; ageText($("frame-age"), s.frame.age_s, s.stale_s);
      if (String(s.frame.seq) !== img.dataset.want) {
        img.dataset.want = String(s.frame.seq); img.dataset.seq = String(s.frame.seq);
        img.src = "/frame.jpg?seq=" + s.frame.seq;
      }
    }
    if (s.controller) {
      $("phase").textContent = s.controller.phase; ageText($("phase"), s.controller.age_s, s.stale_s);
      $("step").textContent = s.controller.step; $("robot").textContent = s.controller.robot;
      $("message").textContent = s.controller.message;
    }
    if (s.reward) {
      $("reward").textContent = "[" + s.reward.r.map((x) => fmt(x, 3)).join(" ") + "]";
      $("reward-mean").textContent = fmt(s.reward.mean, 3);
      $("reward-bars").innerHTML = s.reward.r.map((x) =>
        '<span class="bar ' + (x >= 0 ? "pos" : "neg") + '" style="width:' + Math.round(Math.abs(x) * 60 + 1) + 'px"></span>'
      ).join(" ");
    }
    if (s.truth && s.truth.pixel_error !== null) {
      const e = $("pixel-error"); e.textContent = s.truth.pixel_error.toFixed(1) + " px";
      e.className = s.truth.pixel_error < %(success_px)g ? "ok" : "bad";
      $("error-3d").textContent = s.truth.error_3d_m === null ? "-" : (s.truth.error_3d_m * 100).toFixed(1) + " cm";
    }
    $("updated").textContent = new Date().toLocaleTimeString();
  } catch (err) { $("updated").textContent = "view server unreachable: " + err; }
  setTimeout(poll, POLL_MS);
}
poll();
</script></body></html>
"""
