// The viewer's controls: the panel's inputs, and the pointer on the canvas (one pointer drags: orbit,
// shift: the light, right button or ctrl: pan; two pinch: zoom and pan; the wheel zooms).
export const $ = (id) => document.getElementById(id);

const termsFromSlider = (v, max) => Math.max(1, Math.round(Math.exp((v / 1000) * Math.log(max))));
const sliderFromTerms = (m, max) => Math.round((1000 * Math.log(m)) / Math.log(max));

// `act` holds the viewer's actions: loadEnvironment(i), lightChanged(), requestLight(), requestReference()
export function buildControls(st, act) {
  $("file").textContent = st.info.file;
  const env = $("env");
  st.info.environments.forEach((name, i) => env.add(new Option(name.split("/").pop(), String(i))));
  env.onchange = async () => {
    st.env = Number(env.value);
    await act.loadEnvironment(st.env);
    act.lightChanged();
  };
  const k = $("k");
  for (let i = 1; i <= st.info.max_k; i++) k.add(new Option(String(i), String(i)));
  k.value = String(st.k);
  k.onchange = () => { st.k = Number(k.value); act.lightChanged(); };
  const terms = $("terms"), max = st.info.max_terms;
  terms.value = sliderFromTerms(st.terms, max);
  $("terms-out").textContent = String(st.terms);
  terms.oninput = () => {
    st.terms = termsFromSlider(Number(terms.value), max);
    $("terms-out").textContent = String(st.terms);
    act.lightChanged();
  };
  $("yaw").oninput = () => act.setLight(Number($("yaw").value), st.pitch);
  $("pitch").oninput = () => act.setLight(st.yaw, Number($("pitch").value));
  $("exposure").oninput = () => {
    st.exposure = Number($("exposure").value);
    $("exposure-out").textContent = `${st.exposure.toFixed(1)} EV`;
    st.dirty = true;
    act.exposureChanged?.();
  };
  $("background").onchange = () => { st.background = $("background").checked; st.dirty = true; };
  $("inset").onchange = () => {
    st.inset = $("inset").checked;
    $("inset-canvas").hidden = !st.inset;
    act.requestLight();
  };
  $("show-ref").onchange = () => { st.showRef = $("show-ref").checked; st.dirty = true; };
  $("reference").onclick = act.requestReference;
  $("collapse").onclick = () => $("panel").classList.toggle("collapsed");
  if (window.innerWidth < 640) $("panel").classList.add("collapsed"); // small windows: the object first
}

// The M slider follows the state
export function showTerms(st) {
  $("terms").value = sliderFromTerms(st.terms, st.info.max_terms);
  $("terms-out").textContent = String(st.terms);
}

// The light sliders follow the state
export function showLight(st) {
  $("yaw").value = st.yaw;
  $("pitch").value = st.pitch;
  $("yaw-out").textContent = `${st.yaw.toFixed(0)}°`;
  $("pitch-out").textContent = `${st.pitch.toFixed(0)}°`;
}

// `act` holds setLight(yaw, pitch), viewChanged() and pan(dx, dy)
export function attachPointer(canvas, st, act) {
  const pointers = new Map();
  let mode = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  const release = () => { if (!pointers.size) { mode = null; st.interacting = false; st.dirty = true; } };
  canvas.addEventListener("pointerdown", (e) => {
    st.interacting = true;
    canvas.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    mode = pointers.size > 1 ? "pinch" : e.shiftKey ? "light" : e.button === 2 || e.ctrlKey ? "pan" : "orbit";
  });
  canvas.addEventListener("pointerup", (e) => { pointers.delete(e.pointerId); release(); });
  canvas.addEventListener("pointercancel", (e) => { pointers.delete(e.pointerId); release(); });
  canvas.addEventListener("pointermove", (e) => {
    const p = pointers.get(e.pointerId);
    if (!p || !st.info) return;
    const dx = e.clientX - p.x, dy = e.clientY - p.y;
    if (mode === "pinch" && pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      const before = Math.hypot(a.x - b.x, a.y - b.y);
      p.x = e.clientX; p.y = e.clientY;
      const after = Math.hypot(a.x - b.x, a.y - b.y);
      if (before > 0 && after > 0) st.cam.radius *= before / after;
      act.pan(dx / 2, dy / 2);
      act.viewChanged();
      return;
    }
    p.x = e.clientX; p.y = e.clientY;
    if (mode === "light") act.setLight(st.yaw + dx * 0.5, st.pitch + dy * 0.5);
    else if (mode === "pan") { act.pan(dx, dy); act.viewChanged(); }
    else if (mode === "orbit") {
      st.cam.azimuth -= dx * 0.008;
      st.cam.elevation = Math.max(-1.55, Math.min(1.55, st.cam.elevation + dy * 0.008));
      act.viewChanged();
    }
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    st.cam.radius *= Math.exp(e.deltaY * 0.001);
    act.viewChanged();
  }, { passive: false });
  window.addEventListener("resize", () => { st.dirty = true; });
}
