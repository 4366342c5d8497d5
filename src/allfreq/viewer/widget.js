// allfreq's notebook widget (allfreq.viewer.widget, an anywidget front-end module).
//
// It runs the page itself, unchanged: the page's ES modules (static/*.js, sent once by the kernel as text) become
// blob: URLs with their "./x.js" imports pointed at one another, and load in an iframe of their own (the page keeps
// its element ids and its window.allfreq). The payloads (geometry, view maps, tables, each object's transport,
// each environment's background and base cubes) come once, as the widget's binary state, and are handed to the
// page as blob: URLs in its static export's scene.json (protocol.js, fetchData): the page relights on its own
// light side, so a light change, by a slider or by Python, gets no light data from the kernel.
//
// The widget's traitlets (yaw, pitch, terms, exposure, environment, camera) follow the page both ways.

const IMPORT = /from\s+"\.\/([\w.]+\.js)"/g;
const SYNC_MS = 120; // a drag's changes reach Python at most this often (the last one always)

function moduleUrls(sources) {
  const urls = {};
  const pending = new Set(Object.keys(sources));
  while (pending.size) {
    let progressed = false;
    for (const name of [...pending]) {
      const deps = [...sources[name].matchAll(IMPORT)].map((m) => m[1]);
      if (!deps.every((d) => urls[d])) continue;
      const text = sources[name].replace(IMPORT, (_, d) => `from "${urls[d]}"`);
      urls[name] = URL.createObjectURL(new Blob([text], { type: "text/javascript" }));
      pending.delete(name);
      progressed = true;
    }
    if (!progressed) throw new Error(`allfreq widget: modules import in a circle: ${[...pending]}`);
  }
  return urls;
}

const close = (a, b) => Math.abs(a - b) < 1e-6;
const sameCamera = (a, b) => a && b && ["origin", "target"].every((k) => a[k] && b[k] && a[k].every((x, i) => close(x, b[k][i])))
  && close(a.fov, b.fov);

function render({ model, el }) {
  const t0 = performance.now();
  const urls = moduleUrls(model.get("_modules"));
  const files = {};
  for (const [route, view] of Object.entries(model.get("_payloads")))
    files[route] = URL.createObjectURL(new Blob([view]));
  const info = { ...model.get("_info"), export: { files, parts: {} } };
  const scene = URL.createObjectURL(new Blob([JSON.stringify(info)], { type: "application/json" }));
  const all = [...Object.values(urls), ...Object.values(files), scene];

  const frame = document.createElement("iframe");
  frame.style.cssText = `width: 100%; height: ${model.get("height")}px; border: 0; display: block;`;
  frame.title = "allfreq viewer";
  frame.srcdoc = `<!doctype html><html lang="en"><head><meta charset="utf-8">
<meta name="allfreq-static" content="" data-scene="${scene}"><style>${model.get("_css")}</style></head>
<body>${model.get("_body")}<script type="module" src="${urls["viewer.js"]}"></script></body></html>`;
  el.appendChild(frame);
  model.on("change:height", () => { frame.style.height = `${model.get("height")}px`; });

  let page = null, applying = false, timer = null, gone = false;
  const stateOf = () => {
    const st = page.state;
    return { yaw: st.yaw, pitch: st.pitch, terms: st.terms, exposure: st.exposure, environment: st.env,
             camera: page.camera() };
  };
  const push = () => { // the page's state into the model (only what changed)
    timer = null;
    if (!page || gone) return;
    const now = stateOf();
    let changed = false;
    for (const [key, value] of Object.entries(now)) {
      const old = model.get(key);
      if (key === "camera" ? sameCamera(old, value) : close(old, value)) continue;
      model.set(key, value);
      changed = true;
    }
    if (changed) model.save_changes();
  };
  const changed = () => {
    if (applying || timer) return;
    timer = setTimeout(push, SYNC_MS);
  };
  const apply = (fn) => { // a change from Python: into the page, not echoed back
    if (!page) return;
    applying = true;
    try { fn(); } finally { applying = false; }
  };
  const setCamera = () => {
    const c = model.get("camera");
    if (c && c.origin && c.target && !sameCamera(c, page.camera())) page.setCamera(c.origin, c.target, c.fov ?? 40);
  };
  const setLight = () => {
    const st = page.state;
    if (!close(st.yaw, model.get("yaw")) || !close(st.pitch, model.get("pitch"))) page.setLight(model.get("yaw"), model.get("pitch"));
  };
  const setEnvironment = () => {
    const select = frame.contentDocument.getElementById("env"), i = model.get("environment");
    if (page.state.env === i || i < 0 || i >= select.options.length) return;
    select.value = String(i);
    select.dispatchEvent(new Event("change"));
  };

  const wait = () => {
    if (gone) return;
    const api = frame.contentWindow && frame.contentWindow.allfreq;
    if (api && api.stats.errors.length) {
      model.set("status", `error: ${api.stats.errors[0]}`);
      model.save_changes();
      return;
    }
    if (!api || !api.ready || !api.idle()) { setTimeout(wait, 50); return; }
    page = api;
    apply(() => {
      if (model.get("camera")?.origin) setCamera();
      setLight();
      if (page.state.terms !== model.get("terms") && model.get("terms") > 0) page.setTerms(model.get("terms"));
      page.setExposure(model.get("exposure"));
      setEnvironment();
    });
    page.onchange = changed;
    model.set("first_frame_ms", performance.now() - t0);
    const gpu = page.state.gpu ? ` (GPU memory ${(page.state.gpu.bytes / 2 ** 20).toFixed(0)} MiB)` : "";
    model.set("status", `ready: the page's own light side${gpu}`);
    push();
    model.save_changes();
  };
  frame.addEventListener("load", wait);

  model.on("change:yaw", () => apply(setLight));
  model.on("change:pitch", () => apply(setLight));
  model.on("change:terms", () => apply(() => { if (page.state.terms !== model.get("terms")) page.setTerms(model.get("terms")); }));
  model.on("change:exposure", () => apply(() => page.setExposure(model.get("exposure"))));
  model.on("change:camera", () => apply(setCamera));
  model.on("change:environment", () => apply(setEnvironment));

  return () => {
    gone = true;
    if (timer) clearTimeout(timer);
    frame.remove();
    for (const u of all) URL.revokeObjectURL(u);
  };
}

export default { render };
