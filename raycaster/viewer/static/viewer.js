// raycaster view: the page. It speaks only the JSON API of raycaster/viewer/app.py:
// GET /api/scene, POST /api/edit, GET /api/render, GET /api/probe.
// No framework and no build step: this file is served as it is.
"use strict";

const config = JSON.parse(document.getElementById("config").textContent);
const $ = (id) => document.getElementById(id);
const img = $("render");

let scene = null; // the server's scene JSON (key paths as in the scene file)
let frames = 0; // images shown so far (the browser tests wait on it)
let restarts = 0; // renders the server began for this page and cancelled for a newer edit

// ---------------------------------------------------------------- vectors

const sub = (a, b) => a.map((x, i) => x - b[i]);
const add = (a, b) => a.map((x, i) => x + b[i]);
const scale = (a, s) => a.map((x) => x * s);
const dot = (a, b) => a.reduce((s, x, i) => s + x * b[i], 0);
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => Math.sqrt(dot(a, a));
const unit = (a) => scale(a, 1 / norm(a));
// Rodrigues: v rotated by angle about the unit axis k.
function rotate(v, k, angle) {
  const c = Math.cos(angle), s = Math.sin(angle);
  return add(add(scale(v, c), scale(cross(k, v), s)), scale(k, dot(k, v) * (1 - c)));
}
// Numbers as the probe's text shows them (six significant digits, as raycaster probe).
const fmt = (x) => (x === null || x === undefined ? "—" : Number(x.toPrecision(6)).toString());
const fmtv = (v) => "(" + v.map(fmt).join(", ") + ")";
// Enough digits for an edit to survive the round trip, few enough to read.
const tidy = (x) => Number(x.toPrecision(7));

// ---------------------------------------------------------------- messages

function showError(text) {
  const e = $("error");
  e.textContent = text.trim();
  e.hidden = false;
}
function clearError() {
  $("error").hidden = true;
}
async function failure(response) {
  return (await response.text()).trim() || `${response.status} ${response.statusText}`;
}

// ---------------------------------------------------------------- edits: latest wins, never interleaved

// An edit is sent only when no edit is in flight and the frame of the last one has been
// shown; what comes meanwhile (a drag's pointer moves, a slider) is folded into the next
// edit. The server cancels a render when a newer edit comes, so sending every pointer move
// would cancel every render of a long drag and show nothing until it stopped; this way the
// picture follows the pointer at the rate the server renders.
let pending = {}; // edits not yet sent, key path -> value (a newer value replaces an older one)
let editing = false; // an edit request is in flight

function queueEdit(changes) {
  Object.assign(pending, changes);
  pumpEdits();
}

async function pumpEdits() {
  if (editing || framing || Object.keys(pending).length === 0) return;
  const body = pending;
  pending = {};
  editing = true;
  try {
    const r = await fetch("/api/edit", {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify(body),
    });
    if (r.ok) {
      clearError();
      setScene(await r.json());
      requestFrame();
    } else {
      showError(await failure(r));
      // The scene is unchanged on the server: put the controls back, the one typed in too.
      await loadScene(true);
    }
  } catch (err) {
    showError(`the viewer's server cannot be reached (${err})`);
  } finally {
    editing = false;
    pumpEdits();
  }
}

// ---------------------------------------------------------------- frames: one request at a time, the newest state

let framing = false;
let frameWanted = false;
let shown = { width: 0, height: 0 }; // the size of the image on screen, in render pixels

function renderSize() {
  const mode = $("size").value;
  const sw = scene.image.width, sh = scene.image.height;
  if (mode === "scene") return [sw, sh];
  if (mode !== "window") return mode.split("x").map(Number);
  // The largest image of the scene's aspect ratio that fits the view, one pixel per CSS pixel.
  const box = $("view");
  let w = Math.max(16, box.clientWidth - 2), h = Math.round((w * sh) / sw);
  if (h > box.clientHeight - 2) {
    h = Math.max(16, box.clientHeight - 2);
    w = Math.round((h * sw) / sh);
  }
  return [w, h];
}

// pass null: the API's default (an EXR holds every pass).
function renderURL(format, pass) {
  const [w, h] = renderSize();
  const which = pass === null ? "" : `&pass=${encodeURIComponent(pass)}`;
  return `/api/render?width=${w}&height=${h}${which}&format=${format}`;
}

function requestFrame() {
  frameWanted = true;
  if (!framing) pumpFrames();
}

async function pumpFrames() {
  framing = true;
  try {
    while (frameWanted) {
      frameWanted = false;
      const pass = $("pass").value;
      const [w, h] = renderSize();
      const t0 = performance.now();
      let r;
      try {
        r = await fetch(renderURL("png", pass), { cache: "no-store" });
      } catch (err) {
        showError(`the viewer's server cannot be reached (${err})`);
        break;
      }
      if (!r.ok) {
        showError(await failure(r));
        continue;
      }
      const blob = await r.blob();
      const url = URL.createObjectURL(blob);
      const old = img.src;
      img.src = url;
      try {
        await img.decode();
      } catch (err) {
        // A newer src replaced this one before it decoded: nothing to show from it.
      }
      if (old.startsWith("blob:")) URL.revokeObjectURL(old);
      img.style.width = `${w}px`;
      img.style.height = `${h}px`;
      shown = { width: w, height: h };
      frames += 1;
      img.dataset.frames = String(frames);
      img.dataset.version = r.headers.get("X-Raycaster-Version") || "";
      restarts += Number(r.headers.get("X-Raycaster-Restarts") || 0);
      img.dataset.restarts = String(restarts);
      img.dataset.width = String(w);
      img.dataset.height = String(h);
      const timing = Object.fromEntries(
        (r.headers.get("Server-Timing") || "").split(",").filter(Boolean).map((part) => {
          const [name, dur] = part.trim().split(";dur=");
          return [name, Number(dur)];
        })
      );
      const total = performance.now() - t0;
      $("status").textContent =
        `${w} x ${h}, ${pass} · render ${fmtms(timing.render)} · PNG ${fmtms(timing.encode)} · ` +
        `round trip ${fmtms(total)} · ${(blob.size / 1024).toFixed(0)} KiB · edit ${img.dataset.version}`;
      updateSaveLinks();
    }
  } finally {
    framing = false;
    pumpEdits(); // what the user did while this frame was coming
  }
}
const fmtms = (ms) => (Number.isFinite(ms) ? `${ms.toFixed(1)} ms` : "—");

function updateSaveLinks() {
  const [w, h] = renderSize();
  const pass = $("pass").value;
  $("save-png").href = renderURL("png", pass);
  $("save-png").download = `${config.stem}-${pass}-${w}x${h}.png`;
  $("save-exr").href = renderURL("exr", null);
  $("save-exr").download = `${config.stem}-${w}x${h}.exr`;
}

// ---------------------------------------------------------------- controls

// Every control knows its key path; setScene() refreshes those not being edited.
const bound = []; // {key, set(value)}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("data-")) e.setAttribute(k, v);
    else e[k] = v;
  }
  for (const c of children) e.append(c);
  return e;
}

function row(label, control, title = "") {
  return el("div", { class: "row", title }, el("span", {}, label), control);
}

function numberInput(key, { min, max, step }) {
  const input = el("input", { type: "number", step: String(step), "data-key": key });
  if (min !== undefined) input.min = String(min);
  if (max !== undefined) input.max = String(max);
  return input;
}

// Three number fields for a vec3 or an RGB value, sent as one edit of the whole array.
function vectorControl(path, opts) {
  const key = keyOf(path);
  const inputs = [0, 1, 2].map((i) => numberInput(`${key}[${i}]`, opts));
  const wrap = el("div", { class: "vec", "data-key": key }, ...inputs);
  for (const input of inputs) {
    input.addEventListener("change", () => {
      const value = inputs.map((x) => Number(x.value));
      if (value.every(Number.isFinite)) queueEdit({ [key]: value });
    });
  }
  bound.push({
    path,
    set(value, force) {
      inputs.forEach((x, i) => {
        if (force || document.activeElement !== x) x.value = String(tidy(value[i]));
      });
    },
  });
  return wrap;
}

// A slider and a number field for one number; `log` maps the slider logarithmically (alpha spans 1..1000s).
function scalarControl(path, { min, max, step, log = false }) {
  const key = keyOf(path);
  const toSlider = (v) => (log ? (1000 * Math.log(v / min)) / Math.log(max / min) : v);
  const fromSlider = (s) => (log ? min * Math.pow(max / min, s / 1000) : s);
  const range = el("input", { type: "range", "data-key": key });
  range.min = String(log ? 0 : min);
  range.max = String(log ? 1000 : max);
  range.step = log ? "1" : String(step);
  const number = numberInput(key, { min, step });
  range.addEventListener("input", () => {
    const v = tidy(fromSlider(Number(range.value)));
    number.value = String(v);
    queueEdit({ [key]: v });
  });
  number.addEventListener("change", () => {
    const v = Number(number.value);
    if (number.value !== "" && Number.isFinite(v)) queueEdit({ [key]: v });
  });
  bound.push({
    path,
    set(value, force) {
      if (force || document.activeElement !== number) number.value = String(tidy(value));
      if (force || document.activeElement !== range) range.value = String(toSlider(value));
    },
  });
  return el("div", { class: "slider" }, range, number);
}

// A control's place in the scene, as an array ["materials", "my red", "diffuse"], and its key path
// spelt as the server reads it: materials."my red".diffuse (bare segments where they can be, else quoted).
const seg = (name) => (/^[A-Za-z0-9_-]+$/.test(name) ? name : JSON.stringify(name));
const keyOf = (path) =>
  path.map((p, i) => (typeof p === "number" ? `[${p}]` : i === 0 ? seg(p) : `.${seg(p)}`)).join("");
function getPath(data, path) {
  let node = data;
  for (const part of path) {
    if (node === undefined || node === null) return undefined;
    node = node[part];
  }
  return node;
}

function buildControls() {
  const box = $("controls");
  box.replaceChildren();
  bound.length = 0;
  const drag = $("drag-mode");
  drag.replaceChildren(el("option", { value: "camera" }, "orbits the camera"));

  (scene.lights || []).forEach((light, i) => {
    const k = `lights[${i}]`;
    const at = (name) => ["lights", i, name];
    const f = el("fieldset", {}, el("legend", {}, `${k} · ${light.type}${light.name ? " · " + light.name : ""}`));
    if ("position" in light) {
      f.append(row("position", vectorControl(at("position"), { step: 0.1 })));
      drag.append(el("option", { value: String(i) }, `moves ${k}`));
    }
    if ("direction" in light) f.append(row("direction", vectorControl(at("direction"), { step: 0.1 })));
    f.append(row("I_a", vectorControl(at("ambient"), { min: 0, step: 0.05 }), "ambient intensity (RGB)"));
    if ("diffuse" in light) f.append(row("I_d", vectorControl(at("diffuse"), { min: 0, step: 0.05 }), "diffuse intensity"));
    if ("specular" in light) f.append(row("I_s", vectorControl(at("specular"), { min: 0, step: 0.05 }), "specular intensity"));
    if (light.type === "spot") {
      f.append(row("cutoff °", scalarControl(at("cutoff"), { min: 0.5, max: 90, step: 0.5 })));
      f.append(row("exponent", scalarControl(at("exponent"), { min: 0, max: 128, step: 0.5 })));
      f.append(row("penumbra", scalarControl(at("penumbra"), { min: 0, max: 90, step: 0.5 }), "soft edge in degrees, at most the cutoff"));
    }
    box.append(f);
  });

  for (const name of Object.keys(scene.materials || {})) {
    const at = (key) => ["materials", name, key];
    const f = el("fieldset", {}, el("legend", {}, `material ${name}`));
    f.append(row("rho_a", vectorControl(at("ambient"), { min: 0, max: 1, step: 0.01 }), "ambient reflectance"));
    f.append(row("rho_d", vectorControl(at("diffuse"), { min: 0, max: 1, step: 0.01 }), "diffuse reflectance"));
    f.append(row("rho_s", vectorControl(at("specular"), { min: 0, max: 1, step: 0.01 }), "specular reflectance"));
    f.append(row("alpha", scalarControl(at("shininess"), { min: 1, max: 1000, step: 1, log: true }), "shininess"));
    box.append(f);
  }

  const cam = el("fieldset", {}, el("legend", {}, `camera · ${scene.camera.type}`));
  cam.append(row("eye", vectorControl(["camera", "eye"], { step: 0.1 })));
  cam.append(row("look_at", vectorControl(["camera", "look_at"], { step: 0.1 })));
  if ("fov" in scene.camera) cam.append(row("fov °", scalarControl(["camera", "fov"], { min: 1, max: 179, step: 0.5 })));
  box.append(cam);
}

// Controls being typed in keep what is typed, unless `force` (the server refused it).
function setScene(data, force = false) {
  const shape = (d) =>
    JSON.stringify([(d.lights || []).map((l) => l.type), Object.keys(d.materials || {}), d.camera.type, "fov" in d.camera]);
  const rebuild = scene === null || shape(scene) !== shape(data);
  scene = data;
  if (rebuild) buildControls();
  for (const b of bound) {
    const v = getPath(scene, b.path);
    if (v !== undefined) b.set(v, force);
  }
}

async function loadScene(force = false) {
  const r = await fetch("/api/scene", { cache: "no-store" });
  if (!r.ok) {
    showError(await failure(r));
    return;
  }
  setScene(await r.json(), force);
}

// ---------------------------------------------------------------- the image: drag, wheel, click

// The camera's frame (u right, v up, w back) and the world size of one pixel at a depth along -w.
function cameraFrame(cam, width, height) {
  const w = unit(sub(cam.eye, cam.look_at));
  const u = unit(cross(cam.up, w));
  const v = cross(w, u);
  let span, perspective = cam.type !== "orthographic";
  if ("window" in cam) {
    const near = cam.near ?? 1;
    span = (cam.window[3] - cam.window[2]) / near; // top - bottom at distance 1 (ortho: in world units)
    if (!perspective) span = cam.window[3] - cam.window[2];
  } else {
    span = 2 * Math.tan(((cam.fov ?? 45) * Math.PI) / 360);
  }
  return { u, v, w, pixel: (depth) => (perspective ? (span * depth) / height : span / height) };
}

let drag = null; // {x, y, moved, mode, eye, position}

img.addEventListener("pointerdown", (ev) => {
  if (ev.button !== 0 || !scene) return;
  img.setPointerCapture(ev.pointerId);
  const mode = $("drag-mode").value;
  drag = { x: ev.clientX, y: ev.clientY, moved: false, mode, eye: scene.camera.eye.slice() };
  if (mode !== "camera") drag.position = scene.lights[Number(mode)].position.slice();
});

img.addEventListener("pointermove", (ev) => {
  if (!drag) return;
  const dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
  if (!drag.moved && Math.hypot(dx, dy) < 3) return; // a click, so far
  drag.moved = true;
  const cam = scene.camera;
  if (drag.mode === "camera") {
    // Orbit about look_at: left-right turns about up, up-down tilts, kept short of the poles.
    const up = unit(cam.up);
    let off = rotate(sub(drag.eye, cam.look_at), up, -dx * 0.008);
    const tilted = rotate(off, unit(cross(off, up)), -dy * 0.008);
    const polar = Math.acos(Math.max(-1, Math.min(1, dot(unit(tilted), up))));
    if (polar > 0.02 && polar < Math.PI - 0.02) off = tilted;
    queueEdit({ "camera.eye": add(cam.look_at, off).map(tidy) });
  } else {
    // The light moves in the plane through it parallel to the image, following the pointer.
    const f = cameraFrame(cam, shown.width, shown.height);
    const depth = Math.max(1e-6, -dot(sub(drag.position, cam.eye), f.w));
    const px = f.pixel(depth) * (shown.height / img.clientHeight);
    const moved = add(drag.position, add(scale(f.u, dx * px), scale(f.v, -dy * px)));
    queueEdit({ [`lights[${drag.mode}].position`]: moved.map(tidy) });
  }
});

img.addEventListener("pointerup", (ev) => {
  if (!drag) return;
  const click = !drag.moved;
  drag = null;
  if (click) probeAt(ev);
});
img.addEventListener("pointercancel", () => (drag = null));

img.addEventListener(
  "wheel",
  (ev) => {
    if (!scene) return;
    ev.preventDefault();
    const cam = scene.camera;
    const factor = Math.exp(Math.sign(ev.deltaY) * Math.min(Math.abs(ev.deltaY), 200) * 0.001);
    if (cam.type === "orthographic") {
      // Moving an orthographic eye changes nothing seen: zoom scales its window instead.
      const window = cam.window.map((x) => tidy(x * factor));
      scene.camera.window = window; // so the next wheel step goes on from here before the server answers
      queueEdit({ "camera.window": window });
      return;
    }
    const eye = add(cam.look_at, scale(sub(cam.eye, cam.look_at), factor)).map(tidy);
    scene.camera.eye = eye;
    queueEdit({ "camera.eye": eye });
  },
  { passive: false }
);

// ---------------------------------------------------------------- the probe panel

async function probeAt(ev) {
  const rect = img.getBoundingClientRect();
  const col = Math.floor(((ev.clientX - rect.left) * shown.width) / rect.width);
  const row = Math.floor(((ev.clientY - rect.top) * shown.height) / rect.height);
  if (col < 0 || row < 0 || col >= shown.width || row >= shown.height) return;
  const r = await fetch(`/api/probe?x=${col}&y=${row}&width=${shown.width}&height=${shown.height}`, { cache: "no-store" });
  if (!r.ok) {
    showError(await failure(r));
    return;
  }
  clearError();
  showProbe(await r.json());
}

function swatch(rgb) {
  const c = rgb.map((x) => Math.round(255 * Math.pow(Math.max(0, Math.min(1, x ?? 0)), 1 / 2.2)));
  return el("span", { class: "swatch", style: `background: rgb(${c.join(",")})` });
}

function td(...children) {
  return el("td", {}, ...children);
}

function showProbe(p) {
  const body = $("probe-body");
  body.replaceChildren();
  body.dataset.row = String(p.pixel.row);
  body.dataset.col = String(p.pixel.col);
  body.dataset.width = String(p.image.width);
  body.dataset.height = String(p.image.height);
  body.append(
    el("p", { class: "mono" }, `pixel (row ${p.pixel.row}, col ${p.pixel.col}) of ${p.image.width} x ${p.image.height}: `,
      p.hit ? `${p.object} (${p.shape}), triangle ${p.triangle}, t = ${fmt(p.t)}, P = ${fmtv(p.point)}` : "the ray hits nothing")
  );
  if (p.hit) {
    const m = p.material;
    body.append(
      el("p", { class: "mono" }, `material ${m.name}: ρ_a = ${fmtv(m.rho_a)}, ` +
        `ρ_d = ${fmtv(m.rho_d)}, ρ_s = ${fmtv(m.rho_s)}, α = ${fmt(m.alpha)}`)
    );
    for (const l of p.lights) {
      const table = el("table", { class: "light" });
      table.append(
        el("caption", { class: "mono" }, `light ${l.name} (${l.type}): I_a = ${fmtv(l.I_a)}, I_d = ${fmtv(l.I_d)}, I_s = ${fmtv(l.I_s)}`),
      );
      const mono = (text) => el("span", { class: "mono" }, text);
      table.append(
        el("tr", {}, el("th", {}, "I ="), el("th", { class: "eq" }, "I_a ρ_a"),
          el("th", { class: "eq" }, "+ f spot I_d ρ_d max(0, s·n)"), el("th", { class: "eq" }, "+ f spot I_s ρ_s max(0, r·v)^α")),
      );
      if (l.type !== "ambient") {
        table.append(
          el("tr", {}, el("th", {}, "vectors"), td(mono(`n = ${fmtv(p.n)}`)), td(mono(`s = ${fmtv(l.s)}`)),
            td(mono(`v = ${fmtv(p.v)}`), el("br"), mono(`r = 2 (n·s) n − s = ${fmtv(l.r)}`))),
          el("tr", {}, el("th", {}, "dot products"), td(mono(`f = ${fmt(l.attenuation)}, spot = ${fmt(l.spot)}`)),
            td(mono(`s·n = ${fmt(l.s_dot_n)}`), el("br"), mono(`max(0, s·n) = ${fmt(l.lambert)}`)),
            td(mono(`r·v = ${fmt(l.r_dot_v)}`), el("br"),
              mono(`max(0, r·v) = ${fmt(l.phong)}, ^${fmt(m.alpha)} = ${fmt(l.phong_alpha)}`))),
        );
      }
      table.append(
        el("tr", {}, el("th", {}, "with"),
          td(mono(`${fmtv(l.I_a)} ${fmtv(m.rho_a)}`)),
          td(mono(`${fmt(l.attenuation)} · ${fmt(l.spot)} · ${fmtv(l.I_d)} ${fmtv(m.rho_d)} · ${fmt(l.lambert)}`)),
          td(mono(`${fmt(l.attenuation)} · ${fmt(l.spot)} · ${fmtv(l.I_s)} ${fmtv(m.rho_s)} · ${fmt(l.phong_alpha)}`))),
        el("tr", {}, el("th", {}, "="),
          td(swatch(l.ambient), mono(fmtv(l.ambient))),
          td(swatch(l.diffuse), mono(fmtv(l.diffuse))),
          td(swatch(l.specular), mono(fmtv(l.specular)))),
      );
      body.append(table);
    }
  }
  const sum = el("p", { class: "sum mono", id: "probe-sum" }, swatch(p.color),
    p.hit
      ? `I = ambient ${fmtv(p.ambient)} + diffuse ${fmtv(p.diffuse)} + specular ${fmtv(p.specular)} = ${fmtv(p.color)}`
      : `I = background = ${fmtv(p.color)}`);
  sum.dataset.color = JSON.stringify(p.color);
  body.append(sum);
}

// ---------------------------------------------------------------- copy scene, passes, size

$("copy-scene").addEventListener("click", async () => {
  const r = await fetch("/api/scene?format=toml", { cache: "no-store" });
  if (!r.ok) {
    showError(await failure(r));
    return;
  }
  const text = await r.text();
  $("toml-text").value = text;
  let note = "The edited scene as a TOML scene file";
  try {
    await navigator.clipboard.writeText(text);
    note += ", copied to the clipboard.";
  } catch (err) {
    note += " (the browser refused the clipboard: select it and copy).";
  }
  $("toml-note").textContent = note + " Comments of the original file are not kept.";
  $("toml-dialog").showModal();
});

for (const name of config.passes) $("pass").append(el("option", { value: name }, name));
$("pass").addEventListener("change", requestFrame);
$("size").addEventListener("change", requestFrame);
let resizeTimer = null;
window.addEventListener("resize", () => {
  if ($("size").value !== "window") return;
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(requestFrame, 150);
});
$("scene-name").textContent = config.scene;

loadScene().then(requestFrame);
