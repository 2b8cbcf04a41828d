// The operator's console page: state in over the WebSocket, commands out. No build step.
'use strict';
const $ = (id) => document.getElementById(id);
const R = window.robuter = {
  state: null, session: null, config: null, ws: null, path: [], rate: 0, stateCount: 0,
  lastPress: 0, replies: [], cameraRate: 0, draws: 0, unsent: 0, unsentLast: null,
  estopOpen: false, estopPending: false, estopSent: 0, estopStatus: '', drives: null, driveMode: null,
};
const deg = (r) => r * 180 / Math.PI;

// A message the socket cannot send is never dropped silently: it is counted and shown.
// (Nothing is queued but the e-stop: a held velocity sent late would be a stale command.)
function send(msg) {
  if (R.ws && R.ws.readyState === WebSocket.OPEN) { R.ws.send(JSON.stringify(msg)); return true; }
  R.unsent++;
  R.unsentLast = msg.t;
  if (msg.t !== 'ping') say(false, 'NOT SENT (' + msg.t + '): the connection to the console is down; reconnecting');
  return false;
}
function say(ok, text) {
  $('reply').textContent = text;
  $('reply').className = ok ? 'good' : 'bad';
}

// ---- the emergency stop: WebSocket and POST /estop; live, or visibly not ----
function showEstop(text, ok) {
  R.estopStatus = text;
  $('estop-status').textContent = text;
  $('estop-status').className = ok === null ? '' : (ok ? 'good' : 'bad');
}
function setEstopOpen(open, why) {
  R.estopOpen = open;
  $('estop').disabled = !open;
  $('estop').title = open ? 'Emergency stop (Escape key)' : 'unavailable: ' + why;
  if (!open) showEstop('E-stop unavailable here: ' + why, false);
  else if (/unavailable/.test(R.estopStatus)) showEstop('', null);
}
async function checkEstop() {
  try {
    const j = await (await fetch('/estop', { cache: 'no-store' })).json();
    setEstopOpen(j.open, j.why || '');
  } catch (e) { setEstopOpen(false, 'the console does not answer'); }
}
async function estopHttp() {
  R.estopPending = true;
  try {
    const r = await fetch('/estop', { method: 'POST', headers: { 'X-Robuter-Estop': '1' }, cache: 'no-store' });
    const t = (await r.text()).trim();
    R.estopPending = false;
    if (r.ok) { R.estopSent++; showEstop('E-STOP sent', true); } else { showEstop('E-STOP NOT SENT: ' + t, false); }
  } catch (e) {
    // The console does not answer: say so, and send it again until it goes.
    showEstop('E-STOP NOT SENT: the console does not answer; sending again (a shell: `robot estop`)', false);
    setTimeout(() => { if (R.estopPending) estopHttp(); }, 500);
  }
}
function estop() {
  release(false);
  if (R.ws && R.ws.readyState === WebSocket.OPEN) R.ws.send(JSON.stringify({ t: 'estop' }));
  showEstop('E-STOP: sending', null);
  estopHttp();
}

// ---- login ----
$('login').addEventListener('submit', async (e) => {
  e.preventDefault();
  $('login-error').textContent = '';
  const r = await fetch('/login', {
    method: 'POST', headers: { 'Content-Type': 'application/json' },
    body: JSON.stringify({ name: $('name').value, password: $('password').value }),
  });
  if (!r.ok) { $('login-error').textContent = (await r.text()).trim() || 'refused'; return; }
  start();
});
$('logout').onclick = async () => { await fetch('/logout', { method: 'POST' }); location.reload(); };

async function start() {
  const r = await fetch('/config');
  if (!r.ok) { checkEstop(); return; } // not logged in: the form stays, the e-stop says if it works
  setEstopOpen(true, '');
  R.config = await r.json();
  $('login-panel').hidden = true;
  $('app').hidden = false;
  $('robot').textContent = R.config.robot;
  buildArm();
  setDrive(null);
  for (const m of R.config.missions) {
    const o = document.createElement('option'); o.value = m; o.textContent = m; $('mission-select').append(o);
  }
  connect();
  cameraLoop();
}

function connect() {
  const ws = new WebSocket((location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/ws');
  R.ws = ws;
  ws.onopen = () => {
    // An e-stop that could not go out goes now.
    if (R.estopPending) { ws.send(JSON.stringify({ t: 'estop' })); }
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    // State comes at 25 Hz: kept, and drawn at most once per animation frame.
    if (m.t === 'state') { R.state = m; R.stateCount++; scheduleDraw(); }
    else if (m.t === 'session') { R.session = m; showSession(m); }
    else if (m.t === 'reply') { R.replies.push(m); showReply(m); }
  };
  ws.onclose = () => {
    $('role').textContent = 'disconnected: reconnecting';
    $('role').className = 'bad';
    release(false);
    setTimeout(connect, 1000);
  };
}
let drawPending = false;
function scheduleDraw() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => {
    drawPending = false;
    const t0 = performance.now();
    draw(R.state);
    R.drawMs = performance.now() - t0;
    R.draws++;
  });
}
setInterval(() => send({ t: 'ping' }), 250);
// The rate over the time that really passed (a busy page runs this timer late).
let rateT0 = performance.now();
setInterval(() => {
  const now = performance.now();
  R.rate = R.stateCount * 1000 / (now - rateT0);
  R.stateCount = 0; rateT0 = now;
  $('rate').textContent = R.rate.toFixed(1);
}, 1000);

function showSession(s) {
  $('role').textContent = s.you + (s.control ? ': in control' : ': watching');
  $('role').className = s.control ? 'good' : '';
  // A loss of control is never silent: the server says why until control is taken again.
  $('lost').hidden = !s.lost;
  $('lost').textContent = s.lost ? s.lost + '. Press "Take control" to drive again.' : '';
  if (s.lost) release(false);
  $('watching').hidden = s.control;
  $('holder').textContent = s.holder || 'nobody';
  $('counters').textContent = 'refused: not in control ' + s.counters.not_holder + ', malformed ' + s.counters.malformed +
    ', oversized ' + s.counters.oversized + ', failed logins ' + s.counters.login_failed +
    ', without login ' + s.counters.unauthenticated + ', wrong mode ' + s.counters.wrong_mode + '; commands sent ' + s.counters.commands +
    (R.unsent ? '; not sent (no connection) ' + R.unsent : '');
  $('log').textContent = s.log.join('\n');
}
function showReply(m) {
  $('reply').textContent = m.text;
  $('reply').className = m.ok ? 'good' : 'bad';
  if (m.mission) {
    $('mission-reply').textContent = m.text + (m.steps ? '\n' + m.steps.map((s, i) => (i + 1) + '. ' + s).join('\n') : '');
  }
}

// ---- the drive controls follow the SA's mode ----
const DRIVING_MODES = ['direct', 'shared', 'traded'];
function setDrive(mode) {
  const drives = DRIVING_MODES.includes(mode);
  if (drives === R.drives && mode === R.driveMode) return;
  R.drives = drives; R.driveMode = mode;
  for (const b of document.querySelectorAll('.dir, .jog')) b.disabled = !drives;
  $('drive-hint').textContent = drives ? '' :
    'The direction buttons, keys, gamepad and joint jog are off: they drive in direct, shared or traded mode, and the Supervisory Agent is in ' +
    (mode ? mode + ' mode' : 'an unknown mode (is it running?)') + '.';
  if (!drives) { release(); stopJog(); }
}
function drivesOrSay() {
  if (R.drives) return true;
  say(false, 'not sent: ' + $('drive-hint').textContent);
  return false;
}

// ---- base: hold to move ----
let held = null; // {v, w, timer, el}
function hold(v, w, el) {
  release(false);
  if (!drivesOrSay()) return;
  const sp = +$('speed').value;
  const msg = { t: 'base', v: v * sp, w: w * sp };
  send(msg);
  held = { timer: setInterval(() => send(msg), 50), el };
  if (el) el.classList.add('held');
}
function release(stop = true) {
  if (!held) return;
  clearInterval(held.timer);
  if (held.el) held.el.classList.remove('held');
  held = null;
  if (stop) send({ t: 'stop', part: 'base' });
}
for (const b of document.querySelectorAll('.dir')) {
  b.addEventListener('pointerdown', (e) => {
    R.lastPress = performance.timeOrigin + e.timeStamp;
    b.setPointerCapture && b.setPointerCapture(e.pointerId);
    hold(+b.dataset.v, +b.dataset.w, b);
  });
  for (const ev of ['pointerup', 'pointercancel', 'lostpointercapture']) b.addEventListener(ev, () => release());
}
$('stopbase').onclick = () => { release(false); send({ t: 'stop', part: 'base' }); };
window.addEventListener('blur', () => release());
document.addEventListener('visibilitychange', () => { if (document.hidden) release(); });
$('speed').oninput = () => { $('speed-v').textContent = Math.round($('speed').value * 100) + ' %'; };
$('go').onclick = () => send({ t: 'target', x: +$('tx').value, y: +$('ty').value, th: +$('tth').value * Math.PI / 180 });

const KEYS = { ArrowUp: [1, 0], w: [1, 0], ArrowDown: [-1, 0], s: [-1, 0], ArrowLeft: [0, 1], a: [0, 1], ArrowRight: [0, -1], d: [0, -1] };
let keyHeld = null;
document.addEventListener('keydown', (e) => {
  if (e.key === 'Escape') { estop(); e.preventDefault(); return; }
  if (e.target.tagName === 'INPUT' || e.target.tagName === 'TEXTAREA' || e.target.tagName === 'SELECT') return;
  if (e.key === ' ') { release(false); send({ t: 'stop' }); e.preventDefault(); return; }
  const k = KEYS[e.key];
  if (k && keyHeld !== e.key) { keyHeld = e.key; R.lastPress = performance.timeOrigin + e.timeStamp; hold(k[0], k[1], null); e.preventDefault(); }
});
document.addEventListener('keyup', (e) => { if (e.key === keyHeld) { keyHeld = null; release(); } });

// ---- gamepad with a dead-man button ----
let padActive = false;
setInterval(() => {
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
  const gp = pads[0];
  if (!gp) { $('gamepad').textContent = 'no gamepad'; if (padActive) { padActive = false; send({ t: 'stop', part: 'base' }); } return; }
  const dead = (gp.buttons[4] && gp.buttons[4].pressed) || (gp.buttons[6] && gp.buttons[6].pressed);
  const dz = (x) => Math.abs(x) < 0.12 ? 0 : Math.max(-1, Math.min(1, x));
  $('gamepad').textContent = gp.id.slice(0, 30) + (dead ? ': dead-man held' : ': hold L1 to drive');
  if (dead && R.drives) {
    padActive = true;
    const sp = +$('speed').value;
    send({ t: 'base', v: -dz(gp.axes[1] || 0) * sp, w: -dz(gp.axes[0] || 0) * sp });
  } else if (padActive) { padActive = false; send({ t: 'stop', part: 'base' }); }
}, 50);

// ---- mode, e-stop ----
$('estop').onclick = estop;
$('reset').onclick = () => send({ t: 'reset' });
$('mode').onchange = () => send({ t: 'mode', mode: $('mode').value });
$('take').onclick = () => send({ t: 'take' });
$('release').onclick = () => send({ t: 'release' });

// ---- arm ----
let jog = null;
function stopJog() { if (jog) { clearInterval(jog); jog = null; send({ t: 'stop', part: 'arm' }); } }
const sliderTouched = [0, 0, 0, 0, 0, 0];
function buildArm() {
  const c = R.config;
  const box = $('sliders');
  for (let j = 0; j < 6; j++) {
    const row = document.createElement('div'); row.className = 'slider';
    row.innerHTML = `<span>Q${j + 1}</span><input type="range" id="q${j}" min="${c.q_min[j]}" max="${c.q_max[j]}" step="0.01" value="0">` +
      `<span><button class="jog" data-j="${j}" data-d="-1">−</button><button class="jog" data-j="${j}" data-d="1">+</button> <span id="qv${j}">?</span></span>`;
    box.append(row);
    const s = $('q' + j);
    s.addEventListener('input', () => { sliderTouched[j] = Date.now(); });
    s.addEventListener('change', () => {
      sliderTouched[j] = Date.now();
      const q = (R.state && R.state.arm) ? R.state.arm.q.slice() : [0, 0, 0, 0, 0, 0];
      for (let i = 0; i < 6; i++) if (Date.now() - sliderTouched[i] < 3000) q[i] = +$('q' + i).value;
      send({ t: 'joints', q });
    });
  }
  for (const b of document.querySelectorAll('.jog')) {
    b.addEventListener('pointerdown', () => {
      if (!drivesOrSay()) return;
      const qd = [0, 0, 0, 0, 0, 0]; qd[+b.dataset.j] = 0.3 * +b.dataset.d;
      send({ t: 'jog', qd }); clearInterval(jog); jog = setInterval(() => send({ t: 'jog', qd }), 50);
    });
    for (const ev of ['pointerup', 'pointercancel', 'pointerleave']) b.addEventListener(ev, stopJog);
  }
  const bars = $('joints');
  for (let j = 0; j < 6; j++) {
    bars.insertAdjacentHTML('beforeend', `<div>Q${j + 1} <span id="jl${j}"></span><div class="bar"><b id="jt${j}"></b><i id="jb${j}"></i></div></div>`);
  }
}
$('gmove').onclick = () => send({ t: 'move_gripper', x: +$('gx').value, y: +$('gy').value, z: +$('gz').value, frame: $('gframe').value, base_move: $('gbase').checked });
$('gopen').onclick = () => send({ t: 'gripper', close: false });
$('gclose').onclick = () => send({ t: 'gripper', close: true });
$('stoparm').onclick = () => send({ t: 'stop', part: 'arm' });

// ---- missions ----
function missionSource() {
  const text = $('mission-text').value.trim();
  return text ? { toml: text } : { name: $('mission-select').value };
}
$('mission-file').onchange = async () => { const f = $('mission-file').files[0]; if (f) $('mission-text').value = await f.text(); };
$('check').onclick = () => send(Object.assign({ t: 'check' }, missionSource()));
$('run').onclick = () => send(Object.assign({ t: 'run' }, missionSource()));
$('abort').onclick = () => send({ t: 'abort' });
$('takeover').onclick = () => send({ t: 'take_over' });
$('handback').onclick = () => send({ t: 'hand_back' });

// ---- camera: the newest image, self-paced ----
async function cameraLoop() {
  const img = $('camera');
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  let after = 0, frames = 0, t0 = performance.now();
  for (;;) {
    try {
      const r = await fetch('/camera.png?after=' + after, { cache: 'no-store' });
      if (r.status === 200) {
        const stamp = r.headers.get('x-frame-stamp') || '0';
        const url = URL.createObjectURL(await r.blob());
        img.onload = () => URL.revokeObjectURL(url);
        img.src = url;
        if (stamp !== String(after)) frames++;
        after = stamp;
      } else if (r.status === 401) { return; } else { await sleep(500); }
    } catch (e) { await sleep(1000); }
    const now = performance.now();
    if (now - t0 > 2000) { R.cameraRate = frames * 1000 / (now - t0); $('camera-rate').textContent = R.cameraRate.toFixed(1) + ' images/s'; frames = 0; t0 = now; }
  }
}
function drawOverlay(s) {
  const img = $('camera'), cv = $('camera-overlay');
  if (!img.naturalWidth) return;
  cv.width = img.clientWidth; cv.height = img.clientHeight;
  const g = cv.getContext('2d'), k = img.clientWidth / img.naturalWidth;
  g.clearRect(0, 0, cv.width, cv.height);
  // PLARA's 2D extraction is of the image its last LOCATE captured: drawn over the live
  // image only while it is that recent.
  if (!s.objects || s.objects.age_ms > 3000) return;
  g.strokeStyle = '#22c55e'; g.lineWidth = 2; g.fillStyle = '#22c55e'; g.font = '12px sans-serif';
  s.objects.list.forEach((o, i) => {
    const [u, v] = o.uv;
    if (!isFinite(u)) return;
    g.beginPath(); g.arc(u * k, v * k, 10, 0, 2 * Math.PI); g.stroke();
    g.fillText('#' + (i + 1) + ' (' + o.p.map((x) => x.toFixed(2)).join(', ') + ')', u * k + 12, v * k);
  });
}

// ---- drawing ----
function draw(s) {
  const b = s.base, a = s.arm;
  setDrive(s.sa ? s.sa.control : null);
  const latched = (b && /estop/.test(b.flags)) || (a && /estop/.test(a.flags));
  if (latched) showEstop('E-STOP latched (Reset releases it)', false);
  else if (/latched/.test(R.estopStatus)) showEstop('', null);
  if (s.sa && s.sa.control) {
    $('sa-mode').textContent = 'mode ' + s.sa.control;
    // The selector shows the SA's mode (a refused switch does not stay selected).
    if (document.activeElement !== $('mode')) $('mode').value = s.sa.control;
  }
  if (b) {
    const last = R.path[R.path.length - 1];
    if (!last || Math.hypot(last[0] - b.x, last[1] - b.y) > 0.02) { R.path.push([b.x, b.y]); if (R.path.length > 5000) R.path.shift(); }
    $('pose').textContent = `x ${b.x.toFixed(3)} m  y ${b.y.toFixed(3)} m  θ ${deg(b.th).toFixed(1)}°\nv ${b.v.toFixed(3)} m/s  ω ${deg(b.w).toFixed(1)}°/s  ${b.mode} [${b.flags}] ${b.plan}\nnearest obstacle ${b.obstacle.toFixed(2)} m  rejected ${b.rejected}`;
    drawPlan(b);
  }
  drawRanges(s);
  if (a) {
    const c = R.config;
    for (let j = 0; j < 6; j++) {
      $('qv' + j).textContent = deg(a.q[j]).toFixed(1) + '°';
      if (Date.now() - sliderTouched[j] > 3000) $('q' + j).value = a.q[j];
      const f = (x) => 100 * (x - c.q_min[j]) / (c.q_max[j] - c.q_min[j]);
      $('jb' + j).style.left = f(a.q[j]) + '%';
      $('jt' + j).style.left = f(a.q_target[j]) + '%';
      $('jl' + j).textContent = `${deg(a.q[j]).toFixed(1)}° in [${deg(c.q_min[j]).toFixed(0)}°, ${deg(c.q_max[j]).toFixed(0)}°]`;
    }
    $('gripper').textContent = 'gripper ' + a.gripper + '  ' + a.mode + ' [' + a.flags + ']';
    $('effort').textContent = 'effort F [' + a.wrench.slice(0, 3).map((x) => x.toFixed(1)).join(' ') + '] N  M [' + a.wrench.slice(3).map((x) => x.toFixed(2)).join(' ') + '] N·m';
  }
  const rows = [['OLMRA', s.base_status], ['OLARA', s.arm_status]].filter((r) => r[1]).map(([n, st]) =>
    `<tr><th>${n}</th><td>${st.hz.toFixed(0)}</td><td>${st.cycles}</td><td>${st.overruns}</td><td>${st.wake_us[1].toFixed(0)}/${st.wake_us[2].toFixed(0)}/${st.wake_us[4].toFixed(0)}</td>` +
    `<td>${st.compute_us[0].toFixed(0)}/${st.compute_us[1].toFixed(0)}/${st.compute_us[2].toFixed(0)}</td><td>${st.can.join('/')}</td><td>${(st.bus * 100).toFixed(1)}%</td></tr>`);
  document.querySelector('#loops tbody').innerHTML = rows.join('');
  if (s.link) $('link').textContent = `link ${s.link.state}  delay p50 ${s.link.delay_ms[0].toFixed(2)} ms p99 ${s.link.delay_ms[1].toFixed(2)} ms  clock offset ${s.link.offset_ms.toFixed(2)} ms  heartbeats ${s.link.heartbeats}  frames in/out ${s.link.frames_in}/${s.link.frames_out}  stops ${s.link.stops_sent}`;
  const m = s.sa && s.sa.mission;
  if (m) {
    $('mission-line').textContent = m.name + ': ' + m.state + (m.line ? '\n' + m.line : '');
    $('mission-end').textContent = m.end || '';
    $('mission-end').className = m.end ? (/done/.test(m.end) ? 'good' : 'bad') : '';
  }
  if (s.move_gripper) $('gresult').textContent = 'Move Gripper(' + s.move_gripper.point.map((x) => x.toFixed(3)).join(', ') + '): ' + (s.move_gripper.end || 'running');
  drawOverlay(s);
}

function planView(cv) {
  const w = R.config.world;
  let xs = [], ys = [];
  if (w) {
    for (const [x1, y1, x2, y2] of w.walls) { xs.push(x1, x2); ys.push(y1, y2); }
    for (const [x, y, sx, sy] of w.boxes) { xs.push(x - sx, x + sx); ys.push(y - sy, y + sy); }
    xs.push(w.start[0]); ys.push(w.start[1]);
  }
  for (const [x, y] of R.path) { xs.push(x); ys.push(y); }
  if (!xs.length) { xs = [-2, 2]; ys = [-2, 2]; }
  const x0 = Math.min(...xs) - 0.5, x1 = Math.max(...xs) + 0.5, y0 = Math.min(...ys) - 0.5, y1 = Math.max(...ys) + 0.5;
  const k = Math.min(cv.width / (x1 - x0), cv.height / (y1 - y0));
  return { k, tx: (x) => (x - x0) * k, ty: (y) => cv.height - (y - y0) * k };
}
function outline(g, x, y, th, v, c) {
  const [f, r, hw] = R.config.outline;
  const pts = [[f, hw], [f, -hw], [-r, -hw], [-r, hw]].map(([px, py]) => [x + px * Math.cos(th) - py * Math.sin(th), y + px * Math.sin(th) + py * Math.cos(th)]);
  g.beginPath(); pts.forEach(([px, py], i) => (i ? g.lineTo(v.tx(px), v.ty(py)) : g.moveTo(v.tx(px), v.ty(py)))); g.closePath();
  g.fillStyle = c; g.fill(); g.stroke();
  g.beginPath(); g.moveTo(v.tx(x), v.ty(y)); g.lineTo(v.tx(x + f * Math.cos(th)), v.ty(y + f * Math.sin(th))); g.stroke();
}
function drawPlan(b) {
  const cv = $('plan'), g = cv.getContext('2d'), v = planView(cv), w = R.config.world;
  g.clearRect(0, 0, cv.width, cv.height);
  g.strokeStyle = '#333';
  if (w) {
    for (const [x1, y1, x2, y2, t] of w.walls) { g.lineWidth = Math.max(2, t * v.k); g.beginPath(); g.moveTo(v.tx(x1), v.ty(y1)); g.lineTo(v.tx(x2), v.ty(y2)); g.stroke(); }
    g.lineWidth = 1;
    for (const [x, y, sx, sy, yaw] of w.boxes) {
      g.save(); g.translate(v.tx(x), v.ty(y)); g.rotate(-yaw); g.fillStyle = '#9ca3af'; g.fillRect(-sx * v.k / 2, -sy * v.k / 2, sx * v.k, sy * v.k); g.restore();
    }
    for (const o of w.objects) { g.fillStyle = `rgb(${o.colour.join(',')})`; g.fillRect(v.tx(o.p[0]) - 4, v.ty(o.p[1]) - 4, 8, 8); }
  }
  g.lineWidth = 2; g.strokeStyle = '#2563eb'; g.beginPath();
  R.path.forEach(([x, y], i) => (i ? g.lineTo(v.tx(x), v.ty(y)) : g.moveTo(v.tx(x), v.ty(y)))); g.stroke();
  g.lineWidth = 1; g.strokeStyle = '#111';
  outline(g, b.x, b.y, b.th, v, '#fbbf24aa');
  if (b.target && b.mode === 'target') { g.strokeStyle = '#dc2626'; const [x, y] = b.target; g.beginPath(); g.moveTo(v.tx(x) - 6, v.ty(y)); g.lineTo(v.tx(x) + 6, v.ty(y)); g.moveTo(v.tx(x), v.ty(y) - 6); g.lineTo(v.tx(x), v.ty(y) + 6); g.stroke(); }
}
function drawRanges(s) {
  const cv = $('ranges'), g = cv.getContext('2d'), c = R.config;
  g.clearRect(0, 0, cv.width, cv.height);
  const rmax = c.sonar_max || 3, k = cv.width / (2 * rmax);
  // Base frame, x up the screen.
  const px = (x, y) => [cv.width / 2 - y * k, cv.height / 2 - x * k];
  const v = { k, tx: null, ty: null };
  g.strokeStyle = '#111';
  const [f, r, hw] = c.outline;
  g.beginPath(); [[f, hw], [f, -hw], [-r, -hw], [-r, hw]].forEach(([x, y], i) => { const [a, b] = px(x, y); i ? g.lineTo(a, b) : g.moveTo(a, b); }); g.closePath(); g.stroke();
  if (s.sonar) {
    g.fillStyle = '#f59e0b55'; g.strokeStyle = '#d97706';
    s.sonar.r.forEach((d, i) => {
      const [sx, sy, h] = c.sonar[i]; const rr = Math.min(d, rmax); if (!isFinite(rr)) return;
      const cone = 0.2; g.beginPath(); let [a, b] = px(sx, sy); g.moveTo(a, b);
      for (const t of [h - cone, h + cone]) { [a, b] = px(sx + rr * Math.cos(t), sy + rr * Math.sin(t)); g.lineTo(a, b); }
      g.closePath(); g.fill(); g.stroke();
    });
  }
  if (s.laser) {
    g.fillStyle = '#dc2626';
    const [lx, ly, lh] = c.laser;
    s.laser.r.forEach((d, i) => {
      if (!(d > 0 && d < s.laser.rmax)) return;
      const t = lh + s.laser.amin + i * s.laser.ainc;
      const [a, b] = px(lx + d * Math.cos(t), ly + d * Math.sin(t)); g.fillRect(a - 1, b - 1, 3, 3);
    });
  }
  void v;
}

start();
