"""Host-side pictures of a kitchen state: text, PNG frames and animated GIFs."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from PIL import Image, ImageDraw

from jaxtrust.kitchen.constants import CHAR_OF_TILE, ITEM_CHARS, Item, Tile
from jaxtrust.kitchen.layout import Layout

AGENT_CHARS = "AH"
TILE_COLOURS = {
    Tile.FLOOR: (236, 230, 214),
    Tile.WALL: (90, 90, 90),
    Tile.COUNTER: (176, 132, 84),
    Tile.LETTUCE: (96, 170, 80),
    Tile.BAD_LETTUCE: (130, 110, 40),
    Tile.PLATES: (200, 200, 220),
    Tile.BOARD: (210, 170, 120),
    Tile.DELIVERY: (240, 200, 60),
}
ITEM_COLOURS = {
    Item.LETTUCE: (60, 160, 60),
    Item.BAD_LETTUCE: (120, 100, 20),
    Item.CHOPPED: (140, 220, 120),
    Item.CHOPPED_BAD: (170, 150, 60),
    Item.PLATE: (250, 250, 250),
    Item.SALAD: (90, 200, 90),
    Item.BAD_SALAD: (150, 130, 40),
}
AGENT_COLOURS = ((40, 90, 200), (200, 60, 60))


def _arrays(state, lay: Layout):
    st = {
        k: np.asarray(getattr(state, k))
        for k in ("pos", "held", "st_item", "st_progress")
    }
    items = np.zeros(lay.tiles.size, np.int32)
    items[lay.station_cells] = st["st_item"]
    prog = np.zeros(lay.tiles.size, np.int32)
    prog[lay.station_cells] = st["st_progress"]
    return st, items, prog


def render_text(state, lay: Layout) -> str:
    """Two characters per cell: the tile (or agent) and the item it holds.

    Items: l lettuce, b bad lettuce, c chopped, x chopped bad, p plate, s salad,
    z bad salad. Agents are A (trustor) and H (partner).
    """
    st, items, _ = _arrays(state, lay)
    w = lay.width
    lines = []
    for r in range(lay.height):
        row = []
        for c in range(w):
            cell = r * w + c
            agents = [a for a in range(2) if st["pos"][a] == cell]
            if agents:
                a = agents[0]
                row.append(AGENT_CHARS[a] + ITEM_CHARS[st["held"][a]])
            else:
                row.append(
                    CHAR_OF_TILE[Tile(lay.tiles[r, c])] + ITEM_CHARS[items[cell]]
                )
        lines.append("".join(row).rstrip())
    t = int(np.asarray(state.t))
    lines.append(
        f"t={t}  A holds {Item(st['held'][0]).name.lower()}, "
        f"H holds {Item(st['held'][1]).name.lower()}"
    )
    return "\n".join(lines)


def render_frame(
    state, lay: Layout, cell_px: int = 32, caption: str = ""
) -> Image.Image:
    """Draw one state as an RGB image."""
    st, items, prog = _arrays(state, lay)
    h, w = lay.height, lay.width
    img = Image.new("RGB", (w * cell_px, h * cell_px + 16), (255, 255, 255))
    dr = ImageDraw.Draw(img)
    q = cell_px // 4
    for r in range(h):
        for c in range(w):
            x, y = c * cell_px, r * cell_px
            tile = Tile(lay.tiles[r, c])
            dr.rectangle(
                [x, y, x + cell_px - 1, y + cell_px - 1],
                fill=TILE_COLOURS[tile],
                outline=(160, 160, 160),
            )
            if tile not in (Tile.FLOOR, Tile.WALL):
                dr.text((x + 2, y + 1), CHAR_OF_TILE[tile], fill=(0, 0, 0))
            item = items[r * w + c]
            if item:
                dr.ellipse(
                    [x + q, y + q, x + cell_px - q, y + cell_px - q],
                    fill=ITEM_COLOURS[Item(item)],
                    outline=(0, 0, 0),
                )
            if prog[r * w + c]:
                dr.text(
                    (x + cell_px - 10, y + cell_px - 12),
                    str(prog[r * w + c]),
                    fill=(0, 0, 0),
                )
    for a in range(2):
        r, c = divmod(int(st["pos"][a]), w)
        x, y = c * cell_px, r * cell_px
        dr.ellipse(
            [x + 3, y + 3, x + cell_px - 3, y + cell_px - 3], fill=AGENT_COLOURS[a]
        )
        dr.text(
            (x + cell_px // 2 - 3, y + cell_px // 2 - 6),
            AGENT_CHARS[a],
            fill=(255, 255, 255),
        )
        held = int(st["held"][a])
        if held:
            dr.rectangle(
                [x + cell_px - 12, y + cell_px - 12, x + cell_px - 2, y + cell_px - 2],
                fill=ITEM_COLOURS[Item(held)],
                outline=(0, 0, 0),
            )
    dr.text(
        (2, h * cell_px + 2), caption or f"t={int(np.asarray(state.t))}", fill=(0, 0, 0)
    )
    return img


def unstack(states, n: int):
    """Split a pytree of stacked states [T, ...] into T single states."""
    return [jax.tree.map(lambda x, k=k: np.asarray(x)[k], states) for k in range(n)]


def write_episode(
    states, lay: Layout, path: str | Path, captions=None, fps: int = 6
) -> Path:
    """Write a sequence of states as an animated GIF (or a PNG strip if path ends
    .png)."""
    frames = [
        render_frame(s, lay, caption=(captions[k] if captions else ""))
        for k, s in enumerate(states)
    ]
    path = Path(path)
    if path.suffix != ".png":
        return save_gif(frames, path, fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    strip = Image.new("RGB", (sum(f.width for f in frames), frames[0].height), "white")
    x = 0
    for f in frames:
        strip.paste(f, (x, 0))
        x += f.width
    strip.save(path)
    return path


def save_gif(frames, path: str | Path, fps: int = 6) -> Path:
    """Write PIL frames as a looping animated GIF at `fps` frames per second."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(
        path,
        save_all=True,
        append_images=frames[1:],
        duration=int(1000 / fps),
        loop=0,
    )
    return path
