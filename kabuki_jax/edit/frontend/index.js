// Entry point of the bundle: the page (`kabuki-jax edit`) and the anywidget front end.
import { mountEditor } from "./editor.js";
import { FaceViewer } from "./viewer.js";
import { httpBackend, widgetBackend } from "./backends.js";

export { FaceViewer, httpBackend, mountEditor, widgetBackend };

function bytesToBuffer(b) {
  const u8 = new Uint8Array(b.buffer || b, b.byteOffset || 0, b.byteLength);
  return u8.slice().buffer;
}

// anywidget's render(): an editor (PointEditor) or a viewer of a fitted face (FaceViewer).
async function render({ model, el }) {
  const box = document.createElement("div");
  box.className = "kj-widget";
  el.append(box);
  if (model.get("kind") === "viewer") {
    box.classList.add("kj-viewer-only");
    const viewer = new FaceViewer(box);
    const show = () => viewer.show(bytesToBuffer(model.get("glb")), { useDrawing: false });
    model.on("change:glb", show);
    await show();
    return () => box.remove();
  }
  await mountEditor(box, widgetBackend(model));
  return () => box.remove();
}

export default { render };

// The page: mount when the document has the app's root element.
if (typeof document !== "undefined") {
  const root = document.getElementById("kabuki-edit-app");
  if (root) {
    mountEditor(root, httpBackend("./")).catch((e) => {
      root.textContent = `kabuki-jax edit could not start: ${e}`;
    });
  }
}
