"""Lazy matplotlib (Agg) import, frame rendering and writing (GIF, MP4, PNG grid).

Everything here runs on the host, outside ``jit``: arrays are converted with
``numpy.asarray`` first.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Callable, List, Optional, Sequence

import numpy as np

__all__ = ["matplotlib", "new_figure", "figure_png", "show", "ffmpeg_available", "render_frames", "write_frames",
           "tile", "frame_indices", "VIZ_HINT", "save_figure"]

VIZ_HINT = "jaxpba.viz needs matplotlib and pillow: pip install 'jaxpba[viz]'"


def matplotlib():
    """The ``matplotlib`` module (clear ImportError pointing to the ``viz`` extra if missing)."""
    try:
        import matplotlib as mpl
    except ImportError as e:
        raise ImportError(VIZ_HINT) from e
    return mpl


def new_figure(figsize=(5.0, 4.0), dpi=80):
    """A matplotlib Figure on its own Agg canvas (no pyplot state, no GUI backend)."""
    matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    fig._repr_png_ = lambda: figure_png(fig)  # shows inline in notebooks without pyplot
    return fig


def figure_png(fig, dpi=None) -> bytes:
    """PNG bytes of a figure."""
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def show(obj):
    """Something a notebook displays: a Figure, or a written ``.png``/``.gif``/``.mp4`` path
    (IPython Image/Video objects; the PNG bytes or the path outside IPython)."""
    try:
        from IPython.display import Image, Video
    except ImportError:
        Image = Video = None
    if hasattr(obj, "savefig"):
        data = figure_png(obj)
        return Image(data=data, format="png") if Image else data
    p = Path(obj)
    if not p.exists():
        raise FileNotFoundError(str(p))
    if Image is None:
        return p
    if p.suffix.lower() == ".mp4":
        return Video(str(p), embed=True)
    return Image(filename=str(p))


def pil_image():
    try:
        from PIL import Image
    except ImportError as e:
        raise ImportError(VIZ_HINT) from e
    return Image


def ffmpeg_available() -> bool:
    """True if an ``ffmpeg`` executable is on PATH (MP4 output needs it)."""
    return shutil.which("ffmpeg") is not None


def frame_indices(num_frames: int, max_frames: Optional[int] = None, frames: Optional[Sequence[int]] = None) -> np.ndarray:
    """Which frames to draw: ``frames`` if given, else all (or ``max_frames`` evenly spaced)."""
    if frames is not None:
        idx = np.asarray(frames, dtype=int).reshape(-1)
        if idx.size == 0:
            raise ValueError("frames: empty selection")
        if idx.min() < -num_frames or idx.max() >= num_frames:
            raise ValueError(f"frames: index out of range [0, {num_frames})")
        return idx % num_frames
    if num_frames < 1:
        raise ValueError("no frames to draw (num_frames = 0)")
    if max_frames is None or max_frames >= num_frames:
        return np.arange(num_frames)
    return np.unique(np.round(np.linspace(0, num_frames - 1, int(max_frames))).astype(int))


def render_frames(fig, update: Callable[[int], None], indices: Sequence[int]) -> List[np.ndarray]:
    """Call ``update(k)`` for each frame index and grab the canvas as (H, W, 3) uint8."""
    out = []
    for k in indices:
        update(int(k))
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())
        out.append(np.array(buf[..., :3]))
    return out


def tile(images: Sequence[np.ndarray], ncols: Optional[int] = None) -> np.ndarray:
    """Tile equally sized (H, W, 3) images into one grid image (white padding)."""
    n = len(images)
    ncols = int(ncols or int(np.ceil(np.sqrt(n))))
    nrows = -(-n // ncols)
    h, w = images[0].shape[:2]
    grid = np.full((nrows * h, ncols * w, 3), 255, np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, ncols)
        grid[r * h:(r + 1) * h, c * w:(c + 1) * w] = im[:h, :w, :3]
    return grid


def _even(im: np.ndarray) -> np.ndarray:
    h, w = im.shape[:2]
    return im[: h - h % 2, : w - w % 2]


def write_frames(images: Sequence[np.ndarray], path, *, fps: float = 20.0, ncols: Optional[int] = None) -> Path:
    """Write frames by the file suffix: ``.gif`` (pillow), ``.mp4`` (ffmpeg), ``.png`` (a grid).

    GIF frames are never merged (pillow drops repeated frames; every frame here carries
    its own label, and ``disposal``/``optimize`` are set so the count is kept).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suf = path.suffix.lower()
    if not images:
        raise ValueError("no frames to write")
    Image = pil_image()
    if suf == ".gif":
        ims = [Image.fromarray(np.ascontiguousarray(im)).convert("P", palette=Image.ADAPTIVE, colors=255)
               for im in images]
        dur = max(int(round(1000.0 / float(fps))), 20)
        ims[0].save(path, save_all=True, append_images=ims[1:], duration=dur, loop=0, optimize=False,
                    disposal=1)
    elif suf == ".mp4":
        if not ffmpeg_available():
            raise RuntimeError("MP4 output needs ffmpeg on PATH (not found); write a .gif instead "
                               "or install ffmpeg (e.g. apt-get install ffmpeg)")
        frames = [_even(im) for im in images]
        h, w = frames[0].shape[:2]
        raw = b"".join(np.ascontiguousarray(f).tobytes() for f in frames)
        err = ""
        for codec in (["-vcodec", "libx264", "-pix_fmt", "yuv420p"], ["-vcodec", "mpeg4", "-q:v", "3"]):
            cmd = ["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
                   "-r", str(fps), "-i", "-", "-an", *codec, str(path)]
            proc = subprocess.run(cmd, input=raw, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            if proc.returncode == 0:
                break
            err = proc.stderr.decode(errors="replace")[-500:]
        else:
            raise RuntimeError(f"ffmpeg failed: {err}")
    elif suf == ".png":
        Image.fromarray(tile(images, ncols)).save(path)
    else:
        raise ValueError(f"path: unsupported suffix {suf!r}; use .gif, .mp4 or .png (a frame grid)")
    return path


def save_figure(fig, path, dpi=None) -> Path:
    """Save a matplotlib figure (PNG/PDF/SVG by suffix), return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path
