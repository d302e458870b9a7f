"""Figures of the evaluation as PNG files (matplotlib's Agg canvas; host-only).

Every function takes plain dicts and arrays and an output path, draws a figure of
``size_px`` pixels exactly (no tight bounding box), writes it and returns the path:
- ``team_reward_bars``: mean team reward per method with 95% CIs, one panel per
  layout and one pooled (Fig. 5 and 10), from the results dict of ``report``;
- ``belief_dynamics``: inferred A, B, I against the step for each switching partner,
  the switch step drawn, the trustor's waiting shaded (Fig. 6 and 11);
- ``binary_vs_continuous``: binary against continuous ABI per layout (Fig. 12);
- ``frame_grid``: rendered frames (``render.render_frame``) in labelled rows (Fig. 7);
- ``training_curves``: each learner's team reward per episode in its own training
  co-play against the environment steps, a line per seed and their mean.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image, ImageDraw

from jaxtrust.kitchen.partners import SWITCH_KINDS, SWITCHES

METHOD_COLOURS = {
    "trustpomdp": "#1f77b4",
    "trustpomdp_continuous": "#17becf",
    "pomdp": "#ff7f0e",
    "fcp": "#2ca02c",
    "mep": "#d62728",
}
TRAIT_COLOURS = ("#2ca02c", "#1f77b4", "#9467bd")  # A, B, I
DPI = 100


def _figure(size_px, dpi=DPI):
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path, dpi=DPI) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def _panels(results, layouts, pooled):
    lays = list(results["layouts"]) if layouts is None else list(layouts)
    panels = [(lay, results["layouts"][lay]["methods"]) for lay in lays]
    if pooled and results.get("pooled", {}).get("methods"):
        panels.append(("all layouts (pooled)", results["pooled"]["methods"]))
    return panels


def _bars(ax, cells: dict, names, colours=None):
    """Bars with asymmetric CI error bars for the named cells present."""
    names = [m for m in names if m in cells]
    mean = np.array([cells[m]["mean"] for m in names])
    lo = np.array([cells[m]["ci95"][0] for m in names])
    hi = np.array([cells[m]["ci95"][1] for m in names])
    colours = [(colours or METHOD_COLOURS).get(m, "#7f7f7f") for m in names]
    x = np.arange(len(names))
    ax.bar(x, mean, color=colours, yerr=np.stack([mean - lo, hi - mean]), capsize=4)
    ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    ax.axhline(0, color="black", lw=0.6)


def team_reward_bars(
    results: dict,
    path,
    layouts=None,
    methods=None,
    pooled=True,
    size_px=None,
    dpi=DPI,
    ylabel="team reward per episode",
) -> Path:
    """Mean team reward per method with 95% CI error bars: a panel per layout, plus the
    pooled one. Default size: 300 px wide per panel by 400 px. Any other per-method
    value in the same form (the study's ratings) draws alike, with its ylabel."""
    panels = _panels(results, layouts, pooled)
    size_px = size_px or (300 * len(panels), 400)
    fig = _figure(size_px, dpi)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (title, cells) in zip(axes, panels, strict=True):
        _bars(ax, cells, methods or list(cells))
        ax.set_title(title.replace("_", " "), fontsize=10)
    axes[0].set_ylabel(ylabel)
    fig.subplots_adjust(bottom=0.3, wspace=0.35, left=0.08, right=0.98)
    return _save(fig, path, dpi)


def binary_vs_continuous(
    results: dict,
    path,
    binary="trustpomdp",
    continuous="trustpomdp_continuous",
    size_px=(800, 400),
    dpi=DPI,
) -> Path:
    """Grouped bars of the binary and continuous ABI trustors per layout and pooled."""
    panels = [
        (t, c)
        for t, c in _panels(results, None, True)
        if binary in c and continuous in c
    ]
    fig = _figure(size_px, dpi)
    ax = fig.subplots()
    x = np.arange(len(panels))
    bars = ((binary, "binary ABI"), (continuous, "continuous ABI"))
    for k, (m, label) in enumerate(bars):
        mean = np.array([c[m]["mean"] for _, c in panels])
        lo = np.array([c[m]["ci95"][0] for _, c in panels])
        hi = np.array([c[m]["ci95"][1] for _, c in panels])
        ax.bar(
            x + (k - 0.5) * 0.38,
            mean,
            width=0.38,
            label=label,
            color=METHOD_COLOURS.get(m, "#7f7f7f"),
            yerr=np.stack([mean - lo, hi - mean]),
            capsize=4,
        )
    ax.set_xticks(x, [t.replace("_", " ") for t, _ in panels], fontsize=8)
    ax.set_ylabel("team reward per episode")
    ax.axhline(0, color="black", lw=0.6)
    ax.legend(fontsize=8)
    if not panels:
        ax.text(
            0.5,
            0.5,
            f"no table holds both {binary} and {continuous}",
            ha="center",
            transform=ax.transAxes,
        )
    return _save(fig, path, dpi)


def training_curves(
    curves: dict, path, title=None, size_px=(900, 420), dpi=DPI
) -> Path:
    """Team reward per episode of each learner in its training co-play, against the env
    steps per seed. curves: {method: (steps [N], reward [N, seeds])}; thin lines are the
    seeds, the thick line their mean. The partners differ by method (the trustee pool
    for the co-play learners, the self-play population for FCP and MEP), so the curves
    show how far each learner got with its own partners, not a comparison across
    them."""
    fig = _figure(size_px, dpi)
    ax = fig.subplots()
    for m, (steps, reward) in curves.items():
        steps, reward = np.asarray(steps, np.float64), np.asarray(reward, np.float64)
        if reward.ndim != 2 or reward.shape[0] != steps.shape[0]:
            raise ValueError(
                f"{m}: reward [N, seeds] over steps [N] expected, got "
                f"{reward.shape} and {steps.shape}"
            )
        colour = METHOD_COLOURS.get(m, "#7f7f7f")
        ax.plot(steps, reward, color=colour, lw=0.6, alpha=0.45)
        ax.plot(steps, reward.mean(1), color=colour, lw=2.0, label=m)
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("team reward per episode (training)")
    ax.axhline(0, color="black", lw=0.6)
    if title:
        ax.set_title(title, fontsize=10)
    if curves:
        ax.legend(fontsize=8, loc="lower right")
    fig.subplots_adjust(left=0.09, right=0.98, top=0.92, bottom=0.12)
    return _save(fig, path, dpi)


def _switches(kind) -> bool:
    spec = SWITCHES.get(kind)
    return spec is None or spec.before != spec.after


def belief_dynamics(
    beliefs,
    waiting,
    path,
    kinds=None,
    switch_step=None,
    traits=("A", "B", "I"),
    size_px=None,
    dpi=DPI,
) -> Path:
    """Inferred traits against the step, one panel per switching-partner kind.

    beliefs: float [K, T, 3] in [0, 1]; waiting: bool [K, T], True where the trustor
    waits for help (shaded) rather than working alone. switch_step: one step for all
    kinds (drawn on the kinds that switch) or a sequence of K steps or None. Default
    size: 900 px wide by 220 px per kind.
    """
    beliefs, waiting = np.asarray(beliefs, np.float64), np.asarray(waiting, bool)
    if beliefs.ndim != 3 or waiting.shape != beliefs.shape[:2]:
        raise ValueError(
            f"beliefs [K, T, 3] and waiting [K, T] expected, got "
            f"{beliefs.shape} and {waiting.shape}"
        )
    k_n, t_n, _ = beliefs.shape
    if kinds is None:
        kinds = (
            SWITCH_KINDS
            if k_n == len(SWITCH_KINDS)
            else [f"kind {k}" for k in range(k_n)]
        )
    if switch_step is None or np.ndim(switch_step) == 0:
        steps = [switch_step if _switches(kind) else None for kind in kinds]
    else:
        steps = list(switch_step)
    fig = _figure(size_px or (900, 220 * k_n), dpi)
    axes = fig.subplots(k_n, 1, squeeze=False, sharex=True)[:, 0]
    t = np.arange(t_n)
    for k, ax in enumerate(axes):
        ax.fill_between(
            t,
            0,
            1,
            where=waiting[k],
            step="mid",
            color="#ffbb78",
            alpha=0.5,
            transform=ax.get_xaxis_transform(),
            label="trustor waits for help",
        )
        for d, name in enumerate(traits):
            ax.plot(t, beliefs[k, :, d], color=TRAIT_COLOURS[d % 3], lw=1.4, label=name)
        ax.axhline(0.5, color="grey", lw=0.6, ls=":")
        if steps[k] is not None:
            ax.axvline(steps[k], color="black", ls="--", lw=1.0, label="switch")
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel(str(kinds[k]).replace("_", " "), fontsize=9)
    axes[0].legend(fontsize=7, ncol=5, loc="upper right")
    axes[-1].set_xlabel("step")
    height = size_px[1] if size_px else 220 * k_n
    fig.subplots_adjust(
        hspace=0.15,
        left=0.09,
        right=0.98,
        top=1 - 10 / height,
        bottom=min(0.3, 45 / height),
    )
    return _save(fig, path, dpi)


def _image(frame) -> Image.Image:
    if isinstance(frame, Image.Image):
        return frame.convert("RGB")
    arr = np.asarray(frame)
    if arr.dtype != np.uint8:
        arr = np.clip(arr * (255 if arr.max() <= 1 else 1), 0, 255).astype(np.uint8)
    return Image.fromarray(arr).convert("RGB")


LABEL_PX = 18  # height of a row's label strip


def frame_grid(rows: dict, path, pad: int = 4) -> Path:
    """Rows of rendered frames, each with its label above: {label: [frames]}.

    Frames are PIL images (``render.render_frame``) or uint8 [H, W, 3] arrays. The
    image is max_row_width + 2 pad wide and sum(LABEL_PX + frame height + pad) + pad
    high, frames separated by pad pixels.
    """
    if not rows:
        raise ValueError("frame_grid needs at least one row")
    imgs = {label: [_image(f) for f in frames] for label, frames in rows.items()}
    if any(not fs for fs in imgs.values()):
        raise ValueError("every row needs at least one frame")
    widths = [sum(f.width for f in fs) + pad * (len(fs) - 1) for fs in imgs.values()]
    heights = [LABEL_PX + max(f.height for f in fs) + pad for fs in imgs.values()]
    out = Image.new("RGB", (max(widths) + 2 * pad, sum(heights) + pad), "white")
    draw = ImageDraw.Draw(out)
    y = pad
    for (label, fs), h in zip(imgs.items(), heights, strict=True):
        draw.text((pad, y + 3), str(label), fill=(0, 0, 0))
        x = pad
        for f in fs:
            out.paste(f, (x, y + LABEL_PX))
            x += f.width + pad
        y += h
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out.save(path)
    return path
