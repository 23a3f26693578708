// How the editor reaches its session: over HTTP (the page) or widget messages (a notebook).

// The page is served at /<token>/; every URL below is relative to it, so the token travels
// with each request without being written anywhere else.
export function httpBackend(base = "./") {
  const json = async (r) => {
    try {
      return await r.json();
    } catch {
      return { error: `HTTP ${r.status}` };
    }
  };
  return {
    async state() {
      const r = await fetch(`${base}api/state`);
      return r.json();
    },
    async url(name) {
      return `${base}api/${name}.png`;
    },
    async post(name, payload) {
      try {
        const r = await fetch(`${base}api/${name}`, {
          method: "POST",
          headers: { "content-type": "application/json" },
          body: JSON.stringify(payload),
        });
        return { status: r.status, body: await json(r) };
      } catch (e) {
        return { status: 0, body: { error: `the server did not answer (${e})` } };
      }
    },
    async glb(id) {
      const r = await fetch(`${base}api/fit/${id}.glb`);
      if (!r.ok) throw new Error(`GLB ${id}: HTTP ${r.status}`);
      return r.arrayBuffer();
    },
  };
}

// anywidget: requests go to Python as custom messages {id, name, payload}; Python answers
// {id, status, body} (a GLB as the message's one buffer).
export function widgetBackend(model) {
  let next = 1;
  const waiting = new Map();
  model.on("msg:custom", (msg, buffers) => {
    const w = waiting.get(msg.id);
    if (!w) return;
    waiting.delete(msg.id);
    w({ status: msg.status, body: msg.body, buffer: buffers && buffers[0] });
  });
  const ask = (name, payload) =>
    new Promise((resolve) => {
      const id = next++;
      waiting.set(id, resolve);
      model.send({ id, name, payload });
    });
  const blobURL = (bytes, type) => {
    const view = bytes instanceof DataView ? bytes : new Uint8Array(bytes.buffer || bytes);
    return URL.createObjectURL(new Blob([view], { type }));
  };
  return {
    async state() {
      return (await ask("state", {})).body;
    },
    async url(name) {
      const r = await ask(`png/${name}`, {});
      return blobURL(r.buffer, "image/png");
    },
    async post(name, payload) {
      return ask(name, payload);
    },
    async glb(id) {
      const r = await ask("glb", { fit: id });
      if (r.status !== 200) throw new Error(r.body.error);
      const b = r.buffer;
      const u8 = new Uint8Array(b.buffer, b.byteOffset, b.byteLength);
      return u8.slice().buffer;
    },
    changed(payload) {
      model.set("points", payload);
      model.save_changes();
    },
  };
}
