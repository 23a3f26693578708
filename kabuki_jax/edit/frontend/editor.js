// The point editor: the drawing with zoom and pan, the guided anchors, draggable FDP markers,
// the drawn face outline, undo/redo, pose holds, save/export, the Kumadori tab and the 3D view.
//
// It talks to a `backend` (HTTP for `kabuki-jax edit`, widget messages in a notebook):
//   backend.state() -> state; backend.url(name) -> URL of "image" | "reference" | "kumadori";
//   backend.post(name, payload) -> {status, body}; backend.glb(id) -> ArrayBuffer;
//   backend.changed(payload) (optional) -> the points changed (the widget syncs them).
import { FaceViewer } from "./viewer.js";

const SVG = "http://www.w3.org/2000/svg";
const POSE = [
  { key: "yaw_deg", label: "yaw", min: -90, max: 90, step: 0.5, unit: "°" },
  { key: "pitch_deg", label: "pitch", min: -45, max: 45, step: 0.5, unit: "°" },
  { key: "roll_deg", label: "roll", min: -45, max: 45, step: 0.5, unit: "°" },
  { key: "scale", label: "scale", min: -1, max: 1, step: 0.01, unit: "×" }, // log2 of ×ref
];

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function svg(tag, attrs = {}) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
}

const clone = (x) => JSON.parse(JSON.stringify(x));

// Outline vertices are markers named "outline:<index>".
const outlineIndex = (name) =>
  name && name.startsWith("outline:") ? Number(name.slice("outline:".length)) : -1;

function segmentDistance(p, a, b) {
  const [dx, dy] = [b[0] - a[0], b[1] - a[1]];
  const len2 = dx * dx + dy * dy || 1e-12;
  const t = Math.min(1, Math.max(0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2));
  return Math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy);
}

export async function mountEditor(root, backend) {
  const st = await backend.state();
  const ed = new Editor(root, backend, st);
  await ed.start();
  return ed;
}

class Editor {
  constructor(root, backend, st) {
    this.root = root;
    this.backend = backend;
    this.st = st;
    this.desc = Object.fromEntries(st.fdps.map((f) => [f.name, f.description]));
    // The document: what undo/redo step through.
    this.doc = {
      points: {},
      extra: [],
      outline: [], // the face contour, [x, y] in the order drawn (the points file's "outline")
      view: "auto",
      fix: {},
      prior: Boolean(st.prior),
      kpoints: {},
    };
    if (st.points) {
      this.doc.points = clone(st.points.points);
      this.doc.extra = clone(st.points.extra || []);
      this.doc.outline = clone(st.points.outline || []);
      this.doc.view = st.points.view || "auto";
    }
    if (st.kumadori && st.kumadori.points) this.doc.kpoints = clone(st.kumadori.points.points);
    this.undoStack = [];
    this.redoStack = [];
    this.tab = "drawing";
    this.anchorIndex = Object.keys(this.doc.points).length >= st.min_points ? -1 : 0;
    this.skipped = new Set();
    this.fit = null; // the last refit reply
    this.ksuggest = {};
    this.selected = null;
    this.showHidden = true;
    this.outlineMode = false;
    this.hoverName = null;
    this.inflight = false;
    this.dirty = false;
    this.refScale = null;
    this.latencies = [];
    this.build();
  }

  // ------------------------------------------------------------------- layout

  build() {
    const r = this.root;
    r.classList.add("kj-editor");
    r.innerHTML = "";
    this.msg = el("div", { class: "kj-msg", role: "status", "data-testid": "message" });
    const btn = (label, fn, id, title = "") =>
      el("button", { type: "button", "data-testid": id, title, onclick: fn }, label);
    this.tabs = {
      drawing: btn("Drawing", () => this.setTab("drawing"), "tab-drawing"),
      kumadori: btn("Kumadori", () => this.setTab("kumadori"), "tab-kumadori"),
    };
    if (!this.st.kumadori) this.tabs.kumadori.disabled = true;
    this.tabs.drawing.classList.add("on");
    this.viewSel = el("select", { "data-testid": "view", title: "which side the drawing shows" });
    for (const v of ["auto", "front", "left", "right"]) this.viewSel.append(el("option", {}, v));
    this.viewSel.value = this.doc.view;
    this.viewSel.addEventListener("change", () =>
      this.change((d) => (d.view = this.viewSel.value)),
    );
    this.hiddenBox = el("input", { type: "checkbox", checked: "", "data-testid": "show-hidden" });
    this.hiddenBox.addEventListener("change", () => {
      this.showHidden = this.hiddenBox.checked;
      this.draw();
    });
    this.priorBox = el("input", { type: "checkbox", "data-testid": "prior" });
    this.priorBox.checked = this.doc.prior;
    this.priorBox.addEventListener("change", () => {
      const on = this.priorBox.checked;
      this.change((d) => (d.prior = on));
      if (on) this.say("Identity prior on: its first fit compiles (up to a minute).");
    });
    const bar = el(
      "div",
      { class: "kj-bar" },
      el("span", { class: "kj-title" }, "kabuki-jax edit"),
      this.tabs.drawing,
      this.tabs.kumadori,
      el("span", { class: "kj-sep" }),
      btn("Undo", () => this.undo(), "undo", "Ctrl+Z"),
      btn("Redo", () => this.redo(), "redo", "Ctrl+Shift+Z"),
      btn("Delete point", () => this.deleteSelected(), "delete", "Del: back to its suggestion"),
      btn("Add point in 3D", () => this.togglePick(), "add-point", "pick a head vertex"),
      btn("Outline", () => this.toggleOutline(), "outline-mode", "draw the face contour"),
      el("label", {}, "view ", this.viewSel),
      el("label", {}, this.hiddenBox, " hidden points"),
      el(
        "label",
        { title: "fit the identity prior first (as fit --prior): the outline shapes it" },
        this.priorBox,
        " identity prior",
      ),
      el("span", { class: "kj-sep" }),
      btn("Save", () => this.save(false), "save", this.st.points_file || ""),
      btn("Export fit", () => this.exportFit(false), "export", this.st.out_dir || ""),
    );
    this.pickBtn = bar.querySelector('[data-testid="add-point"]');
    this.outlineBtn = bar.querySelector('[data-testid="outline-mode"]');
    // The 2-D canvas: one SVG, a transformed group holding the image and the markers.
    this.svg = svg("svg", { class: "kj-2d", "data-testid": "drawing" });
    this.group = svg("g");
    this.imageEl = svg("image", { x: 0, y: 0 });
    // The outline: a polyline in the order drawn, and the segment that closes the contour.
    this.outlineLine = svg("polyline", { class: "kj-outline", "data-testid": "outline-line" });
    this.outlineClose = svg("line", { class: "kj-outline-close" });
    this.markers = svg("g");
    this.group.append(this.imageEl, this.outlineLine, this.outlineClose, this.markers);
    this.svg.append(this.group);
    const left = el("div", { class: "kj-left" }, this.svg);
    // Right column: anchor guide, 3D view, pose, numbers.
    this.guide = el("div", { class: "kj-guide", "data-testid": "guide" });
    this.obox = el(
      "div",
      { class: "kj-obar", "data-testid": "outline-bar" },
      el("b", {}, "Outline: "),
      "click along the face contour in order (near a segment: insert there); drag a vertex to " +
        "move it, Delete removes the selected one. It shapes the fit with the identity prior. ",
      el(
        "div",
        { class: "kj-buttons" },
        el(
          "button",
          { type: "button", "data-testid": "outline-clear", onclick: () => this.clearOutline() },
          "Clear outline",
        ),
        el("button", { type: "button", onclick: () => this.toggleOutline(false) }, "Done"),
      ),
    );
    this.obox.style.display = "none";
    this.view3d = el("div", { class: "kj-3d", "data-testid": "view3d" });
    this.poseBox = el("div", { class: "kj-pose" });
    this.sliders = {};
    for (const p of POSE) {
      const range = el("input", {
        type: "range",
        min: p.min,
        max: p.max,
        step: p.step,
        value: 0,
        "data-testid": `pose-${p.label}`,
      });
      const hold = el("input", { type: "checkbox", "data-testid": `hold-${p.label}` });
      const out = el("output", {}, "–");
      range.addEventListener("input", () => {
        hold.checked = true;
        out.textContent = this.fmtPose(p, Number(range.value));
      });
      range.addEventListener("change", () => this.setHold(p, true, Number(range.value)));
      hold.addEventListener("change", () => this.setHold(p, hold.checked, Number(range.value)));
      this.sliders[p.key] = { range, hold, out, spec: p };
      this.poseBox.append(
        el("label", { class: "kj-slider" }, el("span", {}, p.label), range, out, hold, "hold"),
      );
    }
    this.numbers = el("div", { class: "kj-numbers", "data-testid": "numbers" });
    const right = el(
      "div",
      { class: "kj-right" },
      this.guide,
      this.obox,
      this.view3d,
      el("div", { class: "kj-hint" }, "drag to orbit · Add point in 3D, then click the head"),
      this.poseBox,
      this.numbers,
    );
    this.hover = el("div", { class: "kj-hover", "data-testid": "hover" });
    r.append(bar, el("div", { class: "kj-main" }, left, right), this.msg, this.hover);
    this.viewer = new FaceViewer(this.view3d, { onPick: (i, p) => this.picked(i, p) });
    this.installPanZoom();
    window.addEventListener("keydown", (e) => this.key(e));
  }

  async start() {
    const imgURL = await this.backend.url("image");
    this.drawingURL = imgURL;
    this.refURL = await this.backend.url("reference");
    if (this.st.kumadori) this.kumadoriURL = await this.backend.url("kumadori");
    await this.viewer.setDrawing(imgURL);
    await this.viewer.show(await this.backend.glb(0), { useDrawing: false });
    this.setImage();
    this.fitView();
    this.renderGuide();
    this.draw();
    if (this.anchorIndex < 0) this.requestRefit();
    else this.say(`Click the ${this.st.anchors[0].hint}.`);
  }

  say(text, kind = "info") {
    this.msg.textContent = text;
    this.msg.dataset.kind = kind;
  }

  fmtPose(p, v) {
    if (p.key === "scale") return `${Math.pow(2, v).toFixed(2)}×`;
    return `${v.toFixed(1)}°`;
  }

  // ------------------------------------------------------------- image, zoom, pan

  currentSize() {
    return this.tab === "drawing" ? this.st.image.size : this.st.kumadori.size;
  }

  setImage() {
    const [w, h] = this.currentSize();
    const url = this.tab === "drawing" ? this.drawingURL : this.kumadoriURL;
    this.imageEl.setAttribute("href", url);
    this.imageEl.setAttribute("width", w);
    this.imageEl.setAttribute("height", h);
  }

  fitView() {
    const [w, h] = this.currentSize();
    const r = this.svg.getBoundingClientRect();
    const s = Math.min(r.width / w, r.height / h) * 0.96;
    this.zoom = { s, x: (r.width - s * w) / 2, y: (r.height - s * h) / 2 };
    this.applyZoom();
  }

  applyZoom() {
    const z = this.zoom;
    this.group.setAttribute("transform", `translate(${z.x} ${z.y}) scale(${z.s})`);
    this.svg.dataset.scale = String(z.s);
    this.svg.dataset.tx = String(z.x);
    this.svg.dataset.ty = String(z.y);
    this.draw();
  }

  toImage(e) {
    const r = this.svg.getBoundingClientRect();
    const z = this.zoom;
    return [(e.clientX - r.left - z.x) / z.s, (e.clientY - r.top - z.y) / z.s];
  }

  installPanZoom() {
    this.svg.addEventListener(
      "wheel",
      (e) => {
        e.preventDefault();
        const r = this.svg.getBoundingClientRect();
        const k = Math.exp(-e.deltaY * 0.0015);
        const z = this.zoom;
        const px = e.clientX - r.left;
        const py = e.clientY - r.top;
        z.x = px - (px - z.x) * k;
        z.y = py - (py - z.y) * k;
        z.s *= k;
        this.applyZoom();
      },
      { passive: false },
    );
    this.svg.addEventListener("pointerdown", (e) => {
      if (e.target.closest && e.target.closest(".kj-marker")) return;
      const start = [e.clientX, e.clientY];
      const z0 = { ...this.zoom };
      let moved = false;
      this.svg.setPointerCapture(e.pointerId);
      const move = (m) => {
        const dx = m.clientX - start[0];
        const dy = m.clientY - start[1];
        if (Math.hypot(dx, dy) > 3) moved = true;
        if (moved) {
          this.zoom.x = z0.x + dx;
          this.zoom.y = z0.y + dy;
          this.applyZoom();
        }
      };
      const up = (u) => {
        this.svg.removeEventListener("pointermove", move);
        this.svg.removeEventListener("pointerup", up);
        if (!moved) this.clickImage(this.toImage(u));
      };
      this.svg.addEventListener("pointermove", move);
      this.svg.addEventListener("pointerup", up);
    });
    this.svg.addEventListener("dblclick", () => this.fitView());
  }

  // ---------------------------------------------------------------- anchors

  renderGuide() {
    const g = this.guide;
    g.innerHTML = "";
    if (this.tab !== "drawing" || this.anchorIndex < 0) {
      g.style.display = "none";
      return;
    }
    g.style.display = "";
    const a = this.st.anchors[this.anchorIndex];
    const [rw, rh] = this.st.reference_size;
    const pic = svg("svg", { viewBox: `0 0 ${rw} ${rh}`, class: "kj-ref" });
    pic.append(svg("image", { href: this.refURL, width: rw, height: rh }));
    for (const b of this.st.anchors) {
      const [x, y] = b.reference_xy;
      const on = b.name === a.name;
      pic.append(svg("circle", { cx: x, cy: y, r: on ? 6 : 3, class: on ? "now" : "other" }));
    }
    const placed = this.st.anchors.filter((b) => b.name in this.doc.points).length;
    g.append(
      el("div", { class: "kj-step" }, `Anchor ${this.anchorIndex + 1} of ${this.st.anchors.length}`),
      pic,
      el("div", { class: "kj-anchor", "data-testid": "anchor-name" }, `${a.name}: ${a.hint}`),
      el(
        "div",
        {},
        el(
          "button",
          { type: "button", "data-testid": "skip", onclick: () => this.nextAnchor(true) },
          "Not visible: skip",
        ),
        " ",
        el(
          "button",
          {
            type: "button",
            "data-testid": "fit-now",
            onclick: () => this.finishAnchors(),
            ...(placed >= this.st.min_points ? {} : { disabled: "" }),
          },
          "Fit now",
        ),
      ),
      el("div", { class: "kj-hint" }, "a profile needs only the visible ones (at least 4)"),
    );
  }

  clickImage(xy) {
    const [w, h] = this.currentSize();
    if (xy[0] < 0 || xy[1] < 0 || xy[0] > w || xy[1] > h) return;
    if (this.tab === "drawing" && this.outlineMode) return this.addOutlinePoint(xy);
    if (this.tab === "drawing" && this.anchorIndex >= 0) {
      const a = this.st.anchors[this.anchorIndex];
      this.change((d) => (d.points[a.name] = xy), { refit: false });
      this.nextAnchor(false);
    }
  }

  nextAnchor(skip) {
    const a = this.st.anchors[this.anchorIndex];
    if (skip) this.skipped.add(a.name);
    this.anchorIndex += 1;
    while (
      this.anchorIndex < this.st.anchors.length &&
      this.st.anchors[this.anchorIndex].name in this.doc.points
    )
      this.anchorIndex += 1;
    if (this.anchorIndex >= this.st.anchors.length) this.finishAnchors();
    else {
      this.renderGuide();
      this.say(`Click the ${this.st.anchors[this.anchorIndex].hint}.`);
    }
  }

  finishAnchors() {
    const n = Object.keys(this.doc.points).length;
    if (n < this.st.min_points) {
      this.anchorIndex = 0;
      while (this.st.anchors[this.anchorIndex].name in this.doc.points) this.anchorIndex += 1;
      this.renderGuide();
      this.say(`${n} points placed; at least ${this.st.min_points} are needed.`, "error");
      return;
    }
    this.anchorIndex = -1;
    this.renderGuide();
    this.requestRefit();
  }

  // ---------------------------------------------------------------- document

  snapshot() {
    return clone(this.doc);
  }

  change(fn, { refit = true } = {}) {
    this.undoStack.push(this.snapshot());
    this.redoStack = [];
    fn(this.doc);
    this.afterChange(refit);
  }

  afterChange(refit = true) {
    this.viewSel.value = this.doc.view;
    this.priorBox.checked = this.doc.prior;
    this.syncHolds();
    this.draw();
    if (this.backend.changed) this.backend.changed(this.payload());
    if (refit && this.anchorIndex < 0) {
      if (this.tab === "drawing") this.requestRefit();
      else this.requestSuggest();
    }
  }

  undo() {
    if (!this.undoStack.length) return;
    this.redoStack.push(this.snapshot());
    this.doc = this.undoStack.pop();
    this.afterChange();
  }

  redo() {
    if (!this.redoStack.length) return;
    this.undoStack.push(this.snapshot());
    this.doc = this.redoStack.pop();
    this.afterChange();
  }

  deleteSelected() {
    const s = this.selected;
    if (!s) return this.say("Select a placed point first (click it).", "error");
    if (this.tab === "kumadori") {
      if (!(s in this.doc.kpoints)) return;
      this.change((d) => delete d.kpoints[s]);
    } else if (outlineIndex(s) >= 0) {
      const i = outlineIndex(s);
      this.change((d) => d.outline.splice(i, 1));
    } else if (s in this.doc.points) {
      this.change((d) => delete d.points[s]);
    } else if (this.doc.extra.some((e) => e.name === s)) {
      this.change((d) => (d.extra = d.extra.filter((e) => e.name !== s)));
    } else return;
    this.selected = null;
  }

  key(e) {
    if (e.target && ["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName)) return;
    if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z") {
      e.preventDefault();
      if (e.shiftKey) this.redo();
      else this.undo();
    } else if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "y") {
      e.preventDefault();
      this.redo();
    } else if (e.key === "Delete" || e.key === "Backspace") {
      this.deleteSelected();
    } else if (e.key === "Escape" && this.outlineMode) {
      this.toggleOutline(false);
    }
  }

  // What Save sends: the whole document, a half-drawn outline included (the server names
  // what is wrong with it). A refit leaves out an outline too short to be a contour yet.
  payload({ forFit = false } = {}) {
    const p = {
      points: clone(this.doc.points),
      extra: clone(this.doc.extra),
      view: this.doc.view,
      fix: clone(this.doc.fix),
      prior: this.doc.prior,
    };
    if (this.doc.outline.length >= (forFit ? 3 : 1)) p.outline = clone(this.doc.outline);
    return p;
  }

  kpayload() {
    return { points: clone(this.doc.kpoints), view: "front" };
  }

  // ---------------------------------------------------------------- pose holds

  setHold(p, on, value) {
    this.change((d) => {
      if (!on) delete d.fix[p.key];
      else if (p.key === "scale") d.fix.scale = this.refScale * Math.pow(2, value);
      else d.fix[p.key] = value;
    });
  }

  syncHolds() {
    const pose = this.fit ? this.fit.pose : null;
    if (pose && this.refScale === null) this.refScale = pose.scale;
    for (const { range, hold, out, spec } of Object.values(this.sliders)) {
      const held = spec.key in this.doc.fix;
      hold.checked = held;
      let v = held ? this.doc.fix[spec.key] : pose ? pose[spec.key] : 0;
      if (spec.key === "scale") v = this.refScale ? Math.log2(v / this.refScale) : 0;
      range.value = String(v);
      out.textContent = pose || held ? this.fmtPose(spec, v) : "–";
    }
  }

  // ---------------------------------------------------------------- fitting

  requestRefit() {
    this.dirty = true;
    if (!this.inflight) this.refitLoop();
  }

  async refitLoop() {
    this.inflight = true;
    this.root.dataset.busy = "1";
    while (this.dirty) {
      this.dirty = false;
      const t0 = performance.now();
      const reply = await this.backend.post("refit", this.payload({ forFit: true }));
      if (reply.status !== 200) {
        this.say(`Refit failed: ${reply.body.error}`, "error");
        this.root.dataset.refit = "error";
        continue;
      }
      this.fit = reply.body;
      const glb = await this.backend.glb(this.fit.fit);
      if (this.tab === "drawing") await this.viewer.show(glb);
      if (!this.oriented) {
        // Look at the first fit from the drawing's side (yaw > 0 shows the subject's left).
        this.viewer.orbitTo(this.fit.pose.yaw_deg);
        this.oriented = true;
      }
      const ms = performance.now() - t0;
      this.latencies.push(ms);
      this.root.dataset.latency = String(ms);
      this.root.dataset.latencies = this.latencies.map((t) => t.toFixed(0)).join(" ");
      this.syncHolds();
      this.draw();
      this.showNumbers(ms);
      this.say("Fitted. Drag a marker to refine; hover for its name.");
    }
    this.inflight = false;
    this.root.dataset.busy = "0";
    this.root.dataset.fits = String(Number(this.root.dataset.fits || 0) + 1);
    this.root.dataset.refit = this.msg.dataset.kind === "error" ? "error" : "ok";
    if (this.tab === "kumadori") this.requestSuggest();
  }

  showNumbers(ms) {
    const f = this.fit;
    const worst = Math.max(0, ...Object.values(f.fit_error_px));
    const t = f.timing_ms;
    let outline = "";
    const k = this.doc.outline.length;
    if (k && f.outline_error_px.length) {
      const errs = [...f.outline_error_px].sort((a, b) => a - b);
      const e = errs[Math.floor(errs.length / 2)];
      outline = ` · outline ${k} points, median ${e.toFixed(1)} px off the head's contour`;
    } else if (k) outline = ` · outline ${k} points (used with the identity prior)`;
    this.numbers.textContent =
      `pose rms ${f.registration_rms_px.toFixed(2)} px · fit max ${worst.toExponential(1)} px · ` +
      `${f.levels} RBF levels${f.prior ? " · identity prior" : ""}${outline} · ` +
      `refit ${t.total.toFixed(0)} ms (server) / ${ms.toFixed(0)} ms`;
  }

  async requestSuggest() {
    const reply = await this.backend.post("kumadori/suggest", this.kpayload());
    if (reply.status !== 200) return this.say(`Kumadori: ${reply.body.error}`, "error");
    this.ksuggest = reply.body.fdps;
    this.draw();
  }

  // ---------------------------------------------------------------- markers

  markerList() {
    const out = [];
    if (this.tab === "kumadori") {
      for (const [n, xy] of Object.entries(this.ksuggest))
        if (!(n in this.doc.kpoints)) out.push({ name: n, xy, kind: "suggested" });
      for (const [n, xy] of Object.entries(this.doc.kpoints))
        out.push({ name: n, xy, kind: "placed" });
      return out;
    }
    if (this.fit && this.anchorIndex < 0) {
      for (const [n, f] of Object.entries(this.fit.fdps)) {
        if (n in this.doc.points) continue;
        if (!f.visible && !this.showHidden) continue;
        out.push({ name: n, xy: f.xy, kind: f.visible ? "suggested" : "hidden" });
      }
    }
    for (const [n, xy] of Object.entries(this.doc.points))
      out.push({ name: n, xy, kind: "placed" });
    for (const e of this.doc.extra) out.push({ name: e.name, xy: e.xy, kind: "extra" });
    this.doc.outline.forEach((xy, i) => out.push({ name: `outline:${i}`, xy, kind: "outline" }));
    return out;
  }

  drawOutline() {
    const o = this.tab === "drawing" ? this.doc.outline : [];
    const s = this.zoom.s;
    this.outlineLine.setAttribute("points", o.map((p) => `${p[0]},${p[1]}`).join(" "));
    this.outlineLine.setAttribute("stroke-width", 2 / s);
    const c = this.outlineClose;
    c.style.display = o.length >= 3 ? "" : "none";
    if (o.length >= 3) {
      const [a, b] = [o[o.length - 1], o[0]];
      for (const [k, v] of [["x1", a[0]], ["y1", a[1]], ["x2", b[0]], ["y2", b[1]]])
        c.setAttribute(k, v);
      c.setAttribute("stroke-width", 1.5 / s);
      c.setAttribute("stroke-dasharray", `${4 / s} ${4 / s}`);
    }
  }

  draw() {
    if (!this.zoom) return;
    const g = this.markers;
    g.innerHTML = "";
    const s = this.zoom.s;
    this.drawOutline();
    const order = { hidden: 0, suggested: 1, outline: 2, placed: 3, extra: 3 };
    const list = this.markerList().sort((a, b) => order[a.kind] - order[b.kind]);
    // A marker under the pointer is rebuilt here; the old node never gets its pointerleave.
    if (!list.some((m) => m.name === this.hoverName)) {
      this.hoverName = null;
      this.hover.textContent = "";
    }
    for (const m of list) {
      const r = (m.kind === "hidden" || m.kind === "outline" ? 4 : 6) / s;
      // Drawing the outline, only its own vertices take the pointer: a click on a point marker
      // along the jaw adds a vertex instead of dragging that point.
      const inert = this.outlineMode && m.kind !== "outline" ? " inert" : "";
      const c = svg(m.kind === "extra" ? "rect" : "circle", {
        class: `kj-marker ${m.kind}${m.name === this.selected ? " selected" : ""}${inert}`,
        "data-name": m.name,
        "data-kind": m.kind,
        "stroke-width": 2 / s,
      });
      if (m.kind === "extra") {
        c.setAttribute("x", m.xy[0] - r);
        c.setAttribute("y", m.xy[1] - r);
        c.setAttribute("width", 2 * r);
        c.setAttribute("height", 2 * r);
      } else {
        c.setAttribute("cx", m.xy[0]);
        c.setAttribute("cy", m.xy[1]);
        c.setAttribute("r", r);
      }
      if (m.kind === "hidden") c.setAttribute("stroke-dasharray", `${2 / s} ${2 / s}`);
      const title = svg("title");
      const d =
        m.kind === "outline"
          ? `vertex ${outlineIndex(m.name) + 1} of ${this.doc.outline.length} of the face outline`
          : this.desc[m.name] || "extra point on a head vertex";
      title.textContent = `${m.name}: ${d}${m.kind === "hidden" ? " (hidden in this view)" : ""}`;
      c.append(title);
      c.addEventListener("pointerenter", () => {
        this.hoverName = m.name;
        this.hover.textContent = title.textContent;
      });
      c.addEventListener("pointerleave", () => {
        this.hoverName = null;
        this.hover.textContent = "";
      });
      c.addEventListener("pointerdown", (e) => this.startDrag(e, m));
      g.append(c);
    }
  }

  startDrag(e, m) {
    e.stopPropagation();
    e.preventDefault();
    this.selected = m.name;
    const start = this.toImage(e);
    const xy0 = [...m.xy];
    let moved = false;
    let before = null;
    // Listen on the window: a refit redraws every marker, this node included, mid-drag.
    const live = (xy) => {
      if (this.tab === "kumadori") this.doc.kpoints[m.name] = xy;
      else if (m.kind === "outline") this.doc.outline[outlineIndex(m.name)] = xy;
      else if (m.kind === "extra") this.doc.extra.find((x) => x.name === m.name).xy = xy;
      else this.doc.points[m.name] = xy;
    };
    const move = (ev) => {
      const p = this.toImage(ev);
      const [w, h] = this.currentSize();
      const xy = [
        Math.min(w, Math.max(0, xy0[0] + p[0] - start[0])),
        Math.min(h, Math.max(0, xy0[1] + p[1] - start[1])),
      ];
      if (!moved) {
        if (Math.hypot(p[0] - start[0], p[1] - start[1]) * this.zoom.s < 2) return;
        moved = true;
        before = this.snapshot();
      }
      live(xy);
      this.draw();
      if (this.tab === "drawing" && this.anchorIndex < 0) this.requestRefit();
    };
    const up = () => {
      window.removeEventListener("pointermove", move);
      window.removeEventListener("pointerup", up);
      if (moved) {
        this.undoStack.push(before);
        this.redoStack = [];
        this.afterChange(true);
      } else this.draw();
    };
    window.addEventListener("pointermove", move);
    window.addEventListener("pointerup", up);
  }

  // ---------------------------------------------------------------- outline

  toggleOutline(on = !this.outlineMode) {
    if (on && this.tab !== "drawing") return this.say("The outline belongs to the drawing tab.");
    this.outlineMode = on;
    this.outlineBtn.classList.toggle("on", on);
    this.obox.style.display = on ? "" : "none";
    this.root.dataset.outline = on ? "1" : "0";
    this.draw();
    if (on) {
      const k = this.doc.outline.length;
      this.say(
        k
          ? `Outline: ${k} points; click to add more, drag to move.`
          : "Outline: click along the face contour, in order (jaw, cheek, forehead).",
      );
    } else if (this.anchorIndex >= 0) {
      this.say(`Click the ${this.st.anchors[this.anchorIndex].hint}.`);
    } else this.say("Outline done.");
  }

  addOutlinePoint(xy) {
    const o = this.doc.outline;
    const s = this.zoom.s;
    // A second click on the last vertex would make a zero-length segment, which no contour has.
    const last = o[o.length - 1];
    if (last && Math.hypot(xy[0] - last[0], xy[1] - last[1]) * s < 3) return;
    // Near a segment (within 6 screen pixels): insert the vertex there, else append it.
    let at = o.length;
    let best = 6 / s;
    for (let i = 0; i + 1 < o.length; i++) {
      const d = segmentDistance(xy, o[i], o[i + 1]);
      if (d < best) [best, at] = [d, i + 1];
    }
    this.change((d) => d.outline.splice(at, 0, xy));
    this.selected = `outline:${at}`;
    this.draw();
    const k = this.doc.outline.length;
    this.say(k < 3 ? `Outline: ${k} of at least 3 points.` : `Outline: ${k} points.`);
  }

  clearOutline() {
    if (!this.doc.outline.length) return;
    this.change((d) => (d.outline = []));
    this.say("Outline cleared (Undo brings it back).");
  }

  // ---------------------------------------------------------------- 3D picking

  togglePick() {
    if (this.tab !== "drawing" || !this.fit) return this.say("Fit the drawing first.", "error");
    this.viewer.picking = !this.viewer.picking;
    this.pickBtn.classList.toggle("on", this.viewer.picking);
    this.say(this.viewer.picking ? "Click a point on the 3D head to add it." : "");
  }

  picked(vertex, p) {
    this.viewer.picking = false;
    this.pickBtn.classList.remove("on");
    const P = this.fit.projection;
    const [w, h] = this.st.image.size;
    const xy = [0, 1].map((r) => P[r][0] * p[0] + P[r][1] * p[1] + P[r][2] * p[2] + P[r][3]);
    xy[0] = Math.min(w, Math.max(0, xy[0]));
    xy[1] = Math.min(h, Math.max(0, xy[1]));
    let k = this.doc.extra.length + 1;
    while (this.doc.extra.some((e) => e.name === `extra${k}`)) k += 1;
    const name = `extra${k}`;
    this.change((d) => d.extra.push({ name, vertex, xy }));
    this.selected = name;
    this.say(`Added ${name} on vertex ${vertex}; drag it to where it belongs.`);
  }

  // ---------------------------------------------------------------- tabs

  setTab(tab) {
    if (tab === this.tab) return;
    this.tab = tab;
    this.tabs.drawing.classList.toggle("on", tab === "drawing");
    this.tabs.kumadori.classList.toggle("on", tab === "kumadori");
    this.root.dataset.tab = tab;
    this.selected = null;
    if (tab !== "drawing" && this.outlineMode) this.toggleOutline(false);
    this.setImage();
    this.fitView();
    this.renderGuide();
    if (tab === "kumadori") this.requestSuggest();
    else if (this.fit) this.showFit(); // the drawing's fit again, not the make-up preview
    this.kbar();
  }

  kbar() {
    if (this.kbox) this.kbox.remove();
    this.kbox = null;
    if (this.tab !== "kumadori") return;
    this.kbox = el(
      "div",
      { class: "kj-kbar" },
      el("b", {}, "Make-up sheet: "),
      "drag the face's points onto the sheet (at least 4), then preview the make-up on the " +
        "fitted face.",
      el(
        "div",
        { class: "kj-buttons" },
        el(
          "button",
          { type: "button", "data-testid": "k-preview", onclick: () => this.kpreview() },
          "Preview on the face",
        ),
        el(
          "button",
          { type: "button", "data-testid": "k-save", onclick: () => this.ksave(false) },
          "Save make-up points",
        ),
      ),
    );
    this.guide.after(this.kbox);
  }

  async showFit() {
    try {
      await this.viewer.show(await this.backend.glb(this.fit.fit));
    } catch (e) {
      this.say(`3D view: ${e.message}`, "error");
    }
  }

  async kpreview() {
    this.say("Mapping the make-up through the MRBF…");
    const reply = await this.backend.post("kumadori/preview", this.kpayload());
    if (reply.status !== 200) return this.say(`Kumadori: ${reply.body.error}`, "error");
    await this.viewer.show(await this.backend.glb(reply.body.fit), { useDrawing: false });
    this.viewer.orbitTo(0); // the sheet is a frontal design: look at the face from the front
    this.say(`Make-up mapped in ${reply.body.seconds.toFixed(1)} s.`);
    this.root.dataset.kpreview = String(Number(this.root.dataset.kpreview || 0) + 1);
  }

  // ---------------------------------------------------------------- writing

  async writeWithConfirm(name, payload, done) {
    let reply = await this.backend.post(name, { ...payload, overwrite: false });
    if (reply.status === 409 && reply.body.exists) {
      if (!window.confirm(reply.body.error)) return this.say("Not written.");
      reply = await this.backend.post(name, { ...payload, overwrite: true });
    }
    if (reply.status !== 200) return this.say(`${reply.body.error}`, "error");
    done(reply.body);
  }

  save() {
    this.say("Saving…");
    return this.writeWithConfirm("save", this.payload(), (b) => {
      const fix = b.fit_args.length ? ` (fit with: ${b.fit_args.join(" ")})` : "";
      this.say(`Saved ${b.n_points} points to ${b.saved}${fix}.`);
      this.root.dataset.saved = String(Number(this.root.dataset.saved || 0) + 1);
    });
  }

  ksave() {
    return this.writeWithConfirm("kumadori/save", this.kpayload(), (b) => {
      this.say(`Saved ${b.n_points} make-up points to ${b.saved}.`);
      this.root.dataset.ksaved = String(Number(this.root.dataset.ksaved || 0) + 1);
    });
  }

  exportFit() {
    this.say("Exporting the full fit (texture, GLB, OBJ, previews)…");
    const p = this.payload();
    if (this.st.kumadori && Object.keys(this.doc.kpoints).length >= this.st.min_points)
      p.kumadori = this.kpayload();
    return this.writeWithConfirm("export", p, (b) => {
      this.say(`Exported to ${b.exported} in ${b.seconds.toFixed(1)} s.`);
      this.root.dataset.exported = "1";
    });
  }
}
