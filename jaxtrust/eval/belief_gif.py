"""An episode drawn with the learner's belief beside the kitchen, as an animated GIF.

Each frame is the kitchen (``render.render_frame``) and a panel: the A, B and I the
learner knew when it chose that step's action, as bars (Beta means; the lighter bar
behind each is its confidence), and their traces over the episode so far, with the
partner's put-downs (what the belief reads) as ticks and a switching partner's switch
step as a dashed line. Drawn with PIL, one frame per step.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from PIL import Image, ImageDraw

from jaxtrust.kitchen import render
from jaxtrust.kitchen.constants import Action
from jaxtrust.kitchen.layout import Layout

DIMS = ("A", "B", "I")
COLOURS = ((214, 120, 30), (40, 130, 200), (60, 160, 80))
PANEL_W = 300


def _panel(episode: dict, t: int, height: int, title: str) -> Image.Image:
    belief, conf = episode["belief"], episode["confidence"]
    steps = belief.shape[0]
    img = Image.new("RGB", (PANEL_W, height), (255, 255, 255))
    dr = ImageDraw.Draw(img)
    dr.text((6, 2), title, fill=(0, 0, 0))
    # bars: one row per dimension
    x0, x1 = 24, PANEL_W - 56
    for d, name in enumerate(DIMS):
        y = 18 + 18 * d
        dr.text((6, y + 1), name, fill=(0, 0, 0))
        dr.rectangle([x0, y, x1, y + 12], outline=(150, 150, 150))
        light = tuple(255 - (255 - c) // 4 for c in COLOURS[d])
        dr.rectangle([x0, y, x0 + int(conf[t, d] * (x1 - x0)), y + 12], fill=light)
        dr.rectangle(
            [x0, y + 3, x0 + int(belief[t, d] * (x1 - x0)), y + 9], fill=COLOURS[d]
        )
        dr.text((x1 + 4, y + 1), f"{belief[t, d]:.2f}", fill=(0, 0, 0))
    # traces of the episode so far
    top, bottom = 78, height - 14
    left, right = 24, PANEL_W - 8
    if bottom - top < 20:
        return img
    dr.rectangle([left, top, right, bottom], outline=(150, 150, 150))
    ymid = bottom - (bottom - top) // 2
    dr.line([left, ymid, right, ymid], fill=(225, 225, 225))
    dr.text((4, top - 2), "1", fill=(0, 0, 0))
    dr.text((4, bottom - 10), "0", fill=(0, 0, 0))

    def x_of(s):
        return left + (right - left) * s / max(steps - 1, 1)

    def y_of(v):
        return bottom - (bottom - top) * float(v)

    sw = episode.get("switch_step")
    if sw is not None and 0 <= sw < steps:
        for y in range(top, bottom, 6):
            dr.line([x_of(sw), y, x_of(sw), min(y + 3, bottom)], fill=(120, 120, 120))
    for s in np.nonzero(episode["put_down"][: t + 1])[0]:
        dr.line([x_of(s), bottom, x_of(s), bottom + 4], fill=(0, 0, 0))
    for d in range(3):
        pts = [(x_of(s), y_of(belief[s, d])) for s in range(t + 1)]
        if len(pts) > 1:
            dr.line(pts, fill=COLOURS[d], width=2)
    dr.text((left, bottom + 2), f"step {t + 1}/{steps}", fill=(0, 0, 0))
    return img


def frames(episode: dict, lay: Layout, title: str = "", every: int = 1) -> list:
    """The frames (PIL images) of `episode` (evaluation.belief_episode), one per
    `every` steps and the last."""
    steps = episode["belief"].shape[0]
    shown = sorted(set(range(0, steps, every)) | {steps - 1})
    out = []
    for t in shown:
        state = jax.tree.map(lambda x, t=t: x[t], episode["states"])
        act = Action(int(episode["action"][t])).name.lower()
        did = "waits" if episode["waits"][t] else act
        kit = render.render_frame(state, lay, caption=f"t={t} A: {did}")
        panel = _panel(episode, t, max(kit.height, 160), title)
        img = Image.new("RGB", (kit.width + PANEL_W, panel.height), (255, 255, 255))
        img.paste(kit, (0, 0))
        img.paste(panel, (kit.width, 0))
        out.append(img)
    return out


def write(
    episode: dict,
    lay: Layout,
    path: str | Path,
    title: str = "",
    every: int = 1,
    fps: int = 8,
) -> Path:
    """Write the episode as an animated GIF (or, for a .png path, its last frame)."""
    shown = frames(episode, lay, title, every)
    path = Path(path)
    if path.suffix.lower() != ".png":
        return render.save_gif(shown, path, fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    shown[-1].save(path)
    return path
