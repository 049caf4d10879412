"""The Beliefs view: every target's belief b_j as bars over the named classes, on one shared 0–1
scale, in one 2-D view (rerun's bar chart view has neither class names nor a fixed axis).

Target j's panel sits in a grid (in the order of the scenario's targets, else of target id;
``COLUMNS`` at most, fewer for few targets, so that the grid is about as tall as wide). In it,
class c's bar spans 0 to b_j(c)·``HEIGHT``: ``STROKES`` thin vertical lines side by side (rerun
0.41 fills no 2-D shape), in the class's colour (the colours of ``truth/targets``), with its value
as a label on top (a belief under about 0.03: the label only). The panel's frame, its title
``target j``, the 0, 0.5 and 1 marks and the class names are the static entity
``coordinator/belief_bars/{j}/axes``, logged with the first belief of j; the bars are
``coordinator/belief_bars/{j}``, a row per belief change. The 2-D view's y axis points down, so a
bar grows towards negative y.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr

from hysense.runtime.records import BeliefRow

COLUMNS = 4
HEIGHT = 3.0  # units for a belief of 1
BAR = 1.6  # spacing of bars (room for a class name under each)
WIDTH = 0.9  # a bar's width
STROKES = 10  # a bar is this many thin vertical lines side by side (rerun 0.41 fills no 2-D shape)
STROKE = WIDTH / STROKES / 2 * 1.2  # their radius (a little overlap; their round caps stick out by this)
TEXT = (230, 230, 230)
FRAME = (110, 110, 110)


def _class_colours() -> tuple[tuple[int, int, int], ...]:
    from hysense.recorder.render import CLASS_COLOURS

    return CLASS_COLOURS


def panel_origin(scene: Any, j: int, classes: int) -> tuple[float, float]:
    """The baseline's left end of target j's panel."""
    order = scene.belief_targets
    i = order.index(j) if j in order else j
    cols = COLUMNS if not order else max(1, min(COLUMNS, round(math.sqrt(len(order) * 0.75))))
    pw = classes * BAR + 1.6
    ph = HEIGHT + 2.9
    return (i % cols) * pw, (i // cols) * ph + HEIGHT + 1.5


def _axes(rec: Any, scene: Any, j: int, n: int) -> None:
    x0, y0 = panel_origin(scene, j, n)
    w = n * BAR
    top = y0 - HEIGHT
    frame = [[[x0, y0], [x0 + w, y0], [x0 + w, top], [x0, top], [x0, y0]]]
    half = [[[x0, y0 - HEIGHT / 2], [x0 + w, y0 - HEIGHT / 2]]]
    names = list(scene.classes) if len(scene.classes) == n else [f"class {c}" for c in range(n)]
    pts = [[x0 + (c + 0.5) * BAR, y0 + 0.35] for c in range(n)] + [[x0 + w / 2, top - 0.95]]
    pts += [[x0 - 0.3, y0], [x0 - 0.3, y0 - HEIGHT / 2], [x0 - 0.3, top]]
    labels = names + [f"target {j}", "0", "0.5", "1"]
    colours = [_class_colours()[c % len(_class_colours())] for c in range(n)] + [TEXT] * 4
    rec.log(f"coordinator/belief_bars/{j}/axes",
            rr.LineStrips2D(frame + half, colors=[FRAME, (70, 70, 70)], radii=[0.02, 0.01]),
            rr.Points2D(pts, labels=labels, colors=colours, radii=[0.01]), static=True)


def belief_bars(rec: Any, scene: Any, b: BeliefRow) -> None:
    """Target ``b.target``'s bars at the stream's current time (and its axes, the first time)."""
    n = len(b.belief)
    key = f"coordinator/belief_bars/{b.target}/axes"
    if key not in scene.named:
        _axes(rec, scene, b.target, n)
        scene.named.add(key)
    x0, y0 = panel_origin(scene, b.target, n)
    p = np.clip(np.asarray(b.belief, dtype=float), 0.0, 1.0)
    xs = x0 + (np.arange(n) + 0.5) * BAR
    offsets = (np.arange(STROKES) + 0.5) / STROKES * WIDTH - WIDTH / 2
    strips, colours = [], []
    cc = _class_colours()
    for c, (x, v) in enumerate(zip(xs, p, strict=True)):
        h = v * HEIGHT
        if h <= 2 * STROKE:  # too short for the caps: nothing but the value label
            continue
        strips += [[[x + dx, y0 - STROKE], [x + dx, y0 - h + STROKE]] for dx in offsets]
        colours += [cc[c % len(cc)]] * STROKES
    rec.log(f"coordinator/belief_bars/{b.target}",
            rr.LineStrips2D(strips, colors=colours, radii=[STROKE]),
            rr.Points2D([[x, y0 - v * HEIGHT - 0.3] for x, v in zip(xs, p, strict=True)],
                        labels=[f"{v:.2f}" for v in p], colors=[TEXT] * n, radii=[0.01]))
