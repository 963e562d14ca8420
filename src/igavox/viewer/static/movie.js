// The movie button: the animation recorded in the page, one pass of the frames the
// spec plays, from the canvas (MediaRecorder on canvas.captureStream), downloaded as
// WebM. Playback shows a frame only when its volumes are on the GPU, so the movie
// has every frame; its timing is the page's (for a movie at an exact rate:
// `igavox render STORE --view view.json -o movie.mp4`).

export function createMovie(viewer, button) {
  let rec = null;
  function stop() { if (rec && rec.state !== "inactive") rec.stop(); }
  async function start() {
    if (rec || typeof MediaRecorder === "undefined" || !viewer.canvas.captureStream) {
      throw new Error("this browser cannot record the canvas (MediaRecorder)");
    }
    const s = viewer.spec, fr = s.frames || {};
    const list = [];
    for (let i = fr.start || 0; i < Math.min(fr.stop == null ? viewer.meta.n_frames : fr.stop, viewer.meta.n_frames);
      i += Math.max(1, fr.stride || 1)) if (viewer.meta.done[i]) list.push(i);
    if (!list.length) throw new Error("no frames to record");
    viewer.pause();
    viewer.setFrame(list[0]);
    await viewer.whenDrawn();
    const stream = viewer.canvas.captureStream(Math.min(60, s.fps));
    const chunks = [];
    rec = new MediaRecorder(stream, { mimeType: MediaRecorder.isTypeSupported("video/webm;codecs=vp9") ? "video/webm;codecs=vp9" : "video/webm" });
    rec.ondataavailable = (e) => { if (e.data.size) chunks.push(e.data); };
    const done = new Promise((resolve) => {
      rec.onstop = () => {
        const blob = new Blob(chunks, { type: "video/webm" });
        const a = document.createElement("a");
        a.href = URL.createObjectURL(blob);
        a.download = `${viewer.meta.name.replace(/\.zarr$/, "")}-movie.webm`;
        a.click();
        rec = null; button.textContent = "movie";
        resolve(blob);
      };
    });
    rec.start(250);
    button.textContent = "stop";
    let seen = 1, lastFrame = list[0];
    const mine = rec;
    viewer.onChange((sp) => {
      if (rec !== mine || sp.frame === lastFrame) return;
      lastFrame = sp.frame; seen++;
      if (seen > list.length || sp.frame === list[0]) { viewer.pause(); setTimeout(stop, 300); }
    });
    viewer.play();
    return done;
  }
  button.addEventListener("click", () => { if (rec) stop(); else start().catch((e) => { button.title = e.message; }); });
  return { start, stop, get recording() { return !!rec; } };
}
