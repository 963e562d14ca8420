"""Images and movies written as complete files or not at all.

Every file goes through :func:`igavox.output.atomic_output`: a temporary
beside the target, read back before it is renamed (a PNG decodes, a movie
holds every frame), so a full disk or a failing encoder never leaves a
broken file under the final name.
"""

from __future__ import annotations

import errno
import glob
import os

import numpy as np

from ..errors import IgavoxError
from ..output import atomic_output

__all__ = ["write_png", "Movie", "prepare_folder", "MOVIES", "FPS_RANGE", "VIEW_FILE"]

MOVIES = (".mp4", ".gif")
VIEW_FILE = "view.json"
#: frame rates each movie format can hold: a GIF's frame delay is a 16-bit count of
#: centiseconds (at most 655 s, at least 10 ms)
FPS_RANGE = {".mp4": (0.01, 1000.0), ".gif": (0.01, 100.0)}


def _incomplete(what: str) -> OSError:
    return OSError(errno.EIO, f"the {what} does not read back complete")


def _check_png(shape):
    def check(tmp: str) -> None:
        from PIL import Image
        with Image.open(tmp) as im:
            im.load()                      # decodes every row: a short file fails here
            if im.size != (shape[1], shape[0]):
                raise _incomplete("PNG")
    return check


def write_png(img: np.ndarray, path: str) -> None:
    """Write ``img`` ``(H, W, 3 or 4) uint8`` to ``path`` (complete, or nothing)."""
    from PIL import Image
    with atomic_output(path, suffix=".png", check=_check_png(img.shape)) as tmp:
        Image.fromarray(img).save(tmp, format="PNG")


class _Ffmpeg:
    """ffmpeg (imageio-ffmpeg's binary) encoding raw RGB frames from a pipe into an mp4.

    Its stderr goes to a temporary file, so a failure (a full disk while it
    writes the trailer) is read back as the reason instead of reaching the
    user's terminal; its exit status is checked at :meth:`close`.
    """

    def __init__(self, path: str, fps: float, size: tuple[int, int]):
        import subprocess
        import tempfile
        from fractions import Fraction
        from imageio_ffmpeg import get_ffmpeg_exe
        w, h = size
        rate = str(Fraction(fps).limit_denominator())
        cmd = [get_ffmpeg_exe(), "-y", "-f", "rawvideo", "-vcodec", "rawvideo",
               "-s", f"{w}x{h}", "-pix_fmt", "rgb24", "-r", rate, "-i", "-", "-an",
               "-vcodec", "libx264", "-pix_fmt", "yuv420p", "-crf", "10"]
        if w % 2 or h % 2:                 # yuv420p needs even sizes
            cmd += ["-vf", f"scale={w + w % 2}:{h + h % 2}"]
        cmd += ["-v", "error", path]
        self.size = size
        self.log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                     stderr=self.log)

    def write(self, img: np.ndarray) -> None:
        if img.shape[:2] != (self.size[1], self.size[0]):
            raise IgavoxError(f"movie frames must all be {self.size[0]}x{self.size[1]}")
        try:
            self.proc.stdin.write(np.ascontiguousarray(img[..., :3]).tobytes())
        except BrokenPipeError:
            raise self._failure() from None

    def _failure(self) -> OSError:
        self.proc.wait()
        self.log.seek(0)
        text = self.log.read().decode(errors="replace")
        for code in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EACCES, errno.EROFS):
            if os.strerror(code) in text:
                return OSError(code, os.strerror(code))
        lines = [x.strip() for x in text.splitlines() if x.strip()]
        return OSError(errno.EIO, f"ffmpeg failed (exit {self.proc.returncode}"
                       + (f": {lines[-1][:200]}" if lines else "") + ")")

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except BrokenPipeError:
            pass
        if self.proc.wait() != 0:
            raise self._failure()
        self.log.close()

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()
        self.log.close()


class Movie:
    """A movie collected frame by frame and written complete at :meth:`finish`.

    mp4 frames stream into ffmpeg (imageio-ffmpeg's) writing a temporary; a GIF
    is saved by Pillow at the end.  :meth:`finish` checks the encoder's own
    result and reads the movie back (its frame count) before renaming it.

    Parameters
    ----------
    path : str
        ``.mp4`` or ``.gif``.
    fps : float
        Frames per second, inside :data:`FPS_RANGE` for the format.
    """

    def __init__(self, path: str, fps: float):
        self.path = os.path.abspath(path)
        self.ext = os.path.splitext(path)[1].lower()
        lo, hi = FPS_RANGE[self.ext]
        if not lo <= fps <= hi:
            raise IgavoxError(f"--fps {fps:g}: a {self.ext} movie plays {lo:g} to {hi:g} "
                              "frames per second")
        self.fps, self.n = float(fps), 0
        self._out = atomic_output(self.path, suffix=self.ext, check=self._check)
        self.tmp = self._out.__enter__()
        self._frames, self._w = [], None

    def add(self, img: np.ndarray) -> None:
        """Append a frame ``(H, W, 3) uint8``."""
        if self.ext == ".mp4":
            if self._w is None:
                self._w = _Ffmpeg(self.tmp, self.fps, (img.shape[1], img.shape[0]))
            self._w.write(img)
        else:
            from PIL import Image
            self._frames.append(Image.fromarray(img))
        self.n += 1

    def _encode(self) -> None:
        if self._w is not None:
            w, self._w = self._w, None
            w.close()                       # waits for ffmpeg; raises on its failure
        elif self._frames:
            first, *rest = self._frames
            first.save(self.tmp, format="GIF", save_all=True, append_images=rest, loop=0,
                       duration=max(10, round(1000.0 / self.fps)))

    def _check(self, tmp: str) -> None:
        if self.ext == ".gif":
            from PIL import Image
            with Image.open(tmp) as im:
                if im.n_frames != self.n:
                    raise _incomplete("GIF")
                im.seek(self.n - 1)
                im.load()
        else:
            import imageio.v2 as iio
            try:
                reader = iio.get_reader(tmp, format="FFMPEG")
                try:
                    n = reader.count_frames()
                finally:
                    reader.close()
            except Exception:
                n = -1
            if n != self.n:
                raise _incomplete("mp4")

    def finish(self) -> None:
        """Encode, read back and rename the movie; on failure nothing is left at the path."""
        try:
            self._encode()
        except BaseException as exc:
            self.abort(exc)
            raise
        self._out.__exit__(None, None, None)

    def abort(self, exc: BaseException) -> None:
        """Throw the movie away after ``exc``; an :class:`OSError` is raised as one line."""
        self._discard()
        self._out.__exit__(type(exc), exc, exc.__traceback__)

    def _discard(self) -> None:
        w, self._w, self._frames = self._w, None, []
        if w is not None:
            w.kill()


def prepare_folder(out: str, view_text: str, overwrite: bool) -> None:
    """A folder of frames resumes only with the same view; ``overwrite`` starts it again."""
    os.makedirs(out, exist_ok=True)
    vf = os.path.join(out, VIEW_FILE)
    frames = glob.glob(os.path.join(glob.escape(out), "frame_*.png"))
    if os.path.exists(vf):
        try:
            with open(vf, encoding="utf-8") as fh:
                same = fh.read() == view_text
        except (OSError, UnicodeDecodeError):
            same = False
        if not same and not overwrite:
            raise IgavoxError(f"{out}: holds frames rendered with another view or size "
                              f"({VIEW_FILE} differs); use a new folder or --overwrite")
        if not same:
            for f in frames:
                os.remove(f)
    elif frames and not overwrite:
        raise IgavoxError(f"{out}: holds frame_*.png files without {VIEW_FILE}; use a new "
                          "folder or --overwrite")
    elif frames:
        for f in frames:
            os.remove(f)
    with atomic_output(vf) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(view_text)
