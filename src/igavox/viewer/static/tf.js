// Transfer function and label colours: the tables come from the Python side
// (igavox.view.tables, the ones the offline renderer uses), posted the view
// spec and answered as JSON; here they only become textures and a colour bar.

function floatTexture(gl, tex, w, h, data) {
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 4);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, w, h, 0, gl.RGBA, gl.FLOAT, data);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
}

export function createTransferFunction(gl, api) {
  const tfTex = gl.createTexture(), palTex = gl.createTexture();
  floatTexture(gl, tfTex, 256, 1, new Float32Array(1024));
  floatTexture(gl, palTex, 1, 2, new Float32Array(8));
  let seq = 0, current = null;

  // Fetch the tables of a spec (latest request wins); resolves to the answer or null if
  // stale.  answer: the request already sent for this spec (startup), if any.
  async function update(spec, answer) {
    const my = ++seq;
    const r = (await (answer || api.send("/api/tf", spec))).json;
    if (my !== seq) return null;
    if (r.table) floatTexture(gl, tfTex, 256, 1, new Float32Array(r.table));
    const n = r.n_patches + 1;
    const pal = new Float32Array(n * 8);
    pal.set(r.labels, 0);                                   // row 0: RGBA per label
    for (let i = 0; i < n; i++) pal[n * 4 + i * 4] = r.visible[i];   // row 1: visible
    floatTexture(gl, palTex, n, 2, pal);
    current = r;
    return r;
  }

  // Colour bar: the table's colours left to right, ticks and title from Python.
  function drawColorbar(box, r) {
    box.innerHTML = "";
    if (!r || !r.table) { box.style.display = "none"; return; }
    box.style.display = "";
    const title = document.createElement("div");
    title.className = "igv-cb-title";
    title.textContent = r.title;
    const c = document.createElement("canvas");
    c.width = 256; c.height = 1;
    c.className = "igv-cb-bar";
    const ctx = c.getContext("2d");
    const img = ctx.createImageData(256, 1);
    for (let i = 0; i < 256; i++) {
      for (let j = 0; j < 3; j++) img.data[i * 4 + j] = Math.round(255 * r.table[i * 4 + j]);
      img.data[i * 4 + 3] = 255;
    }
    ctx.putImageData(img, 0, 0);
    const ticks = document.createElement("div");
    ticks.className = "igv-cb-ticks";
    for (const t of r.ticks) {
      const s = document.createElement("span");
      s.textContent = t.label;
      s.style.left = (100 * t.x) + "%";
      ticks.appendChild(s);
    }
    box.append(title, c, ticks);
  }

  return { update, drawColorbar, textures: () => ({ uTF: tfTex, uPalette: palTex }), current: () => current };
}
