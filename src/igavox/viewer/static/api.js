// Transports between the viewer and its data source: HTTP (igavox view) or
// Jupyter widget messages (igavox.view(store)). Both answer the same requests
// with the same bytes (igavox/viewer/data.py): get(path, params) resolves to
// {json} or {meta, buffer}; errors reject with the server's one-line message.

// fetchImpl: the fetch to use (main.js: one that backs off when the server is gone)
export function httpApi(base, fetchImpl = (...a) => fetch(...a)) {
  const url = (path, params) => {
    const q = new URLSearchParams(params || {}).toString();
    return base + path + (q ? "?" + q : "");
  };
  async function answer(r, binary) {
    if (!r.ok) {
      let msg = r.status + " " + r.statusText;
      try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
      throw new Error(msg);
    }
    if (!binary) return { json: await r.json() };
    const meta = JSON.parse(r.headers.get("X-Igavox-Meta") || "{}");
    return { meta, buffer: await r.arrayBuffer() };
  }
  return {
    get: async (path, params) => answer(await fetchImpl(url(path, params)), false),
    getBinary: async (path, params) => answer(await fetchImpl(url(path, params)), true),
    send: async (path, body, method) => answer(await fetchImpl(url(path), {
      method: method || "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify(body) }), false),
  };
}

export function widgetApi(model) {
  // one request per id; Python answers {id, ok, json | meta, error} (+ one buffer)
  let next = 1;
  const waiting = new Map();
  model.on("msg:custom", (msg, buffers) => {
    if (!msg || msg.kind !== "igavox-reply" || !waiting.has(msg.id)) return;
    const { resolve, reject } = waiting.get(msg.id);
    waiting.delete(msg.id);
    if (!msg.ok) { reject(new Error(msg.error)); return; }
    if (buffers && buffers.length) {
      const b = buffers[0];
      const buffer = b.buffer ? b.buffer.slice(b.byteOffset, b.byteOffset + b.byteLength) : b;
      resolve({ meta: msg.meta, buffer });
    } else {
      resolve({ json: msg.json });
    }
  });
  const request = (method, path, params, body) => new Promise((resolve, reject) => {
    const id = next++;
    waiting.set(id, { resolve, reject });
    model.send({ kind: "igavox-request", id, method, path, params: params || {}, body });
  });
  return {
    get: (path, params) => request("GET", path, params),
    getBinary: (path, params) => request("GET", path, params),
    send: (path, body, method) => request(method || "POST", path, {}, body),
  };
}
