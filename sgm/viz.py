"""Drawing motions over scene images: trajectories and skeletons projected with the crop intrinsics."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgm.skeleton import get_joint_set


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def project_np(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) camera-frame points -> (..., 2) pixels and a mask of points in front (z > 5 cm)."""
    z = points[..., 2]
    ok = z > 0.05
    zs = np.where(ok, z, 1.0)
    uv = np.stack([K[0, 0] * points[..., 0] / zs + K[0, 2], K[1, 1] * points[..., 1] / zs + K[1, 2]], -1)
    return uv, ok


def draw_motion(ax, motion: np.ndarray, K: np.ndarray, joint_set: str, colour, frames=(0, 21, 42, 63),
                lw: float = 1.0, skeleton: bool = True) -> None:
    """Draw a motion (T, J, 3) (camera frame): root path, plus skeletons at ``frames``."""
    js = get_joint_set(joint_set)
    uv, ok = project_np(motion, K)
    r = js.root
    good = ok[:, r]
    ax.plot(uv[good, r, 0], uv[good, r, 1], "-", color=colour, lw=lw)
    if skeleton:
        for t in frames:
            if t >= len(motion) or not ok[t].all():
                continue
            for a, b in js.bones:
                ax.plot(uv[t, [a, b], 0], uv[t, [a, b], 1], "-", color=colour, lw=0.7 * lw)


def sample_sheet(rgb: np.ndarray, K: np.ndarray, real: np.ndarray, fake: np.ndarray, joint_set: str,
                 path: str | Path | None = None, title: str = "", max_rows: int = 4):
    """A grid: per condition the scene crop with the ground truth (left) and K samples (right).

    rgb (B, 3, S, S) in [0, 1]; K (B, 3, 3) crop intrinsics; real (B, T, J, 3); fake (B, k, T, J, 3).
    Returns the figure as an (H, W, 3) uint8 array (and saves it when ``path`` is given).
    """
    plt = _plt()
    B = min(len(rgb), max_rows)
    fig, axes = plt.subplots(B, 2, figsize=(5.0, 2.5 * B), squeeze=False)
    colours = plt.cm.autumn(np.linspace(0, 0.8, fake.shape[1]))
    for i in range(B):
        img = np.clip(np.transpose(rgb[i], (1, 2, 0)), 0, 1)
        S = img.shape[0]
        for j, ax in enumerate(axes[i]):
            ax.imshow(img)
            ax.set_xlim(0, S)
            ax.set_ylim(S, 0)
            ax.axis("off")
        draw_motion(axes[i, 0], real[i], K[i], joint_set, (0.2, 0.9, 0.3))
        for k in range(fake.shape[1]):
            draw_motion(axes[i, 1], fake[i, k], K[i], joint_set, colours[k], skeleton=(k == 0))
        if i == 0:
            axes[0, 0].set_title("ground truth", fontsize=8)
            axes[0, 1].set_title(f"{fake.shape[1]} samples", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.canvas.draw()
    arr = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    if path is not None:
        from sgm.atomic import save_figure

        save_figure(fig, path, dpi=100)
    plt.close(fig)
    return arr


def motion_gif(rgb: np.ndarray, K: np.ndarray, real: np.ndarray, fake: np.ndarray, joint_set: str,
               path: str | Path, scale: int = 3, frame_step: int = 2, motion_fps: float = 30.0) -> Path:
    """An animated GIF of one condition: ground truth (green, left) and K samples (right), frame by frame.

    rgb (3, S, S) in [0, 1]; K (3, 3); real (T, J, 3); fake (k, T, J, 3). Drawn with PIL (a
    matplotlib figure per frame would cost ~50x more). Root paths so far are traced as lines.
    Every ``frame_step``-th frame is drawn and the GIF plays in real time (``motion_fps``).
    """
    from PIL import Image, ImageDraw

    js = get_joint_set(joint_set)
    base = (np.clip(np.transpose(rgb, (1, 2, 0)), 0, 1) * 255).astype(np.uint8)
    S = base.shape[0]
    base = Image.fromarray(base).resize((S * scale, S * scale), Image.NEAREST)
    motions = [real] + list(fake)
    cmap = _plt().cm.autumn(np.linspace(0, 0.8, max(1, len(fake))))
    colours = [(60, 230, 80)] + [tuple(int(255 * c) for c in cmap[k][:3]) for k in range(len(fake))]
    uvs = [project_np(m, K) for m in motions]
    frames = []
    for t in range(0, real.shape[0], frame_step):
        canvas = Image.new("RGB", (2 * S * scale + scale, S * scale), (255, 255, 255))
        canvas.paste(base, (0, 0))
        canvas.paste(base, (S * scale + scale, 0))
        d = ImageDraw.Draw(canvas)
        for i, ((uv, ok), col) in enumerate(zip(uvs, colours)):
            ox = 0 if i == 0 else S * scale + scale
            p = uv * scale + np.array([ox, 0])
            path_pts = [tuple(p[s, js.root]) for s in range(t + 1) if ok[s, js.root]]
            if len(path_pts) > 1:
                d.line(path_pts, fill=col, width=1)
            if ok[t].all() and (i <= 1):  # skeletons of the truth and the first sample; paths for all
                for a, b in js.bones:
                    d.line([tuple(p[t, a]), tuple(p[t, b])], fill=col, width=2)
        frames.append(canvas)
    from sgm.atomic import save_image

    return save_image(frames[0], path, format="GIF", save_all=True, append_images=frames[1:],
                      duration=round(1000 * frame_step / motion_fps), loop=0)


#: One colour for every motion of a blinded clip (the validation GIF draws the truth green).
CLIP_COLOUR = (255, 170, 20)


def motion_clip(rgb: np.ndarray, K: np.ndarray, motion: np.ndarray, joint_set: str, path: str | Path,
                scale: int = 3, frame_step: int = 2, motion_fps: float = 30.0,
                colour: tuple[int, int, int] = CLIP_COLOUR) -> Path:
    """An animated GIF of ONE motion over its scene crop: the projected skeleton frame by frame
    and the root path so far. rgb (3, S, S) in [0, 1]; K (3, 3) crop intrinsics; motion (T, J, 3).

    Unlike ``motion_gif`` nothing in the picture or the file tells where the motion came from
    (one colour, no caption, no GIF comment), so it can be shown blinded in a user study.
    """
    from PIL import Image, ImageDraw

    js = get_joint_set(joint_set)
    base = (np.clip(np.transpose(rgb, (1, 2, 0)), 0, 1) * 255).astype(np.uint8)
    S = base.shape[0]
    # one palette for every frame (the scene's 255 colours and the motion's colour at index 255):
    # frames differ only where the motion is drawn, so the GIF stays small
    base = Image.fromarray(base).resize((S * scale, S * scale), Image.NEAREST).quantize(colors=255)
    palette = (base.getpalette() + [0] * 768)[:768]
    palette[765:768] = list(colour)
    base.putpalette(palette)
    uv, ok = project_np(motion, K)
    p = uv * scale
    width = max(1, scale // 2)
    frames = []
    for t in range(0, motion.shape[0], frame_step):
        canvas = base.copy()
        d = ImageDraw.Draw(canvas)
        path_pts = [tuple(p[s, js.root]) for s in range(t + 1) if ok[s, js.root]]
        if len(path_pts) > 1:
            d.line(path_pts, fill=255, width=width)
        if ok[t].all():
            for a, b in js.bones:
                d.line([tuple(p[t, a]), tuple(p[t, b])], fill=255, width=width + 1)
        frames.append(canvas)
    from sgm.gif import write_gif  # every frame kept: the frame count says nothing of the method

    return write_gif(frames, path, round(1000 * frame_step / motion_fps))
