"""Where the id labels go: beside their disc, on no disc and on no other label, at the zoom of
the layout's view.

Foxglove draws a scale-invariant label as a box of a fixed size in pixels; at the layout's zoom
(``mpp`` metres a pixel) that is a fixed box in metres. Each label tries places around its disc,
nearest first, starting on the side away from the centroid (where a ring or a formation's
outline leaves room), and takes the first that covers no disc and no label placed before it;
if none is free (a cluster tighter than the labels), the one that covers the fewest. Discs are
placed first, so a label never hides a disc where a free place exists.
"""

from __future__ import annotations

import math

import numpy as np

DIRECTIONS = 8  # places tried around a disc, per ring
RINGS = (1.0, 1.7, 2.6)  # distances tried, in multiples of the nearest one
GAP_PX = 2.0  # clear space kept between a label's box and a disc or another box [px]
PAD_PX = 2.0  # Studio's box is a little larger than its text [px]


def box_half(text: str, font_px: float, mpp: float) -> tuple[float, float]:
    """Half the width and half the height of a label's box in metres (a digit is about 0.6 of
    the font size wide)."""
    return ((0.3 * len(text) * font_px + PAD_PX) * mpp, (0.5 * font_px + PAD_PX) * mpp)


def _disc_clearance(p: np.ndarray, half: tuple[float, float], discs: np.ndarray) -> np.ndarray:
    """Distance between each candidate box (centres p[m]) and each disc centre [m, d]."""
    dx = np.maximum(np.abs(p[:, None, 0] - discs[None, :, 0]) - half[0], 0.0)
    dy = np.maximum(np.abs(p[:, None, 1] - discs[None, :, 1]) - half[1], 0.0)
    return np.hypot(dx, dy)


class Placer:
    """Label boxes placed one after the other, each on no disc and on no box placed before."""

    def __init__(self, discs, radius: float, font_px: float, mpp: float) -> None:
        self.discs = np.asarray(discs, dtype=float).reshape(-1, 2)
        self.radius, self.font_px, self.mpp = radius, font_px, mpp
        self.gap = GAP_PX * mpp
        self.placed = np.zeros((0, 2))
        self.halves = np.zeros((0, 2))

    def candidates(self, x, y, clear, text: str, outward) -> tuple[np.ndarray, float, float]:
        """Places to try for boxes of ``text`` beside the points (x[m], y[m]), at least
        ``clear`` metres from them, the direction ``outward[m]`` [rad] first: [m, place, 2]."""
        hw, hh = box_half(text, self.font_px, self.mpp)
        order = np.array([0] + [s for k in range(1, DIRECTIONS) for s in (k, -k)][:DIRECTIONS - 1])
        angles = np.asarray(outward, dtype=float)[:, None] + 2 * math.pi * order / DIRECTIONS
        ux, uy = np.cos(angles), np.sin(angles)
        # the nearest distance at which a box in that direction clears the point by ``clear``
        near = clear + self.gap + np.minimum(hw / np.maximum(np.abs(ux), 1e-9),
                                             hh / np.maximum(np.abs(uy), 1e-9))
        x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[:, None]
        cands = np.concatenate([np.stack([x + f * near * ux, y + f * near * uy], axis=2)
                                for f in RINGS], axis=1)
        return cands, hw, hh

    def on_discs(self, cands: np.ndarray, hw: float, hh: float) -> np.ndarray:
        """How many discs each place's box covers [m, place]."""
        flat = cands.reshape(-1, 2)
        hit = _disc_clearance(flat, (hw, hh), self.discs) < self.radius + self.gap
        return hit.sum(axis=1).reshape(cands.shape[:2])

    def take(self, cands: np.ndarray, on_discs: np.ndarray, hw: float, hh: float
             ) -> tuple[float, float]:
        """The first of the places covering the fewest discs and boxes; it is taken."""
        if len(self.placed):
            on_labels = ((np.abs(cands[:, None, 0] - self.placed[None, :, 0])
                          < hw + self.halves[None, :, 0] + self.gap)
                         & (np.abs(cands[:, None, 1] - self.placed[None, :, 1])
                            < hh + self.halves[None, :, 1] + self.gap)).sum(axis=1)
        else:
            on_labels = 0
        best = cands[int(np.argmin(2 * on_discs + on_labels))]  # the first of the cheapest
        self.placed = np.vstack([self.placed, best[None]])
        self.halves = np.vstack([self.halves, [[hw, hh]]])
        return float(best[0]), float(best[1])

    def near(self, x: float, y: float, clear: float, text: str,
             outward: float = math.pi / 4) -> tuple[float, float]:
        """The centre of a box for ``text`` beside the point (x, y), at least ``clear`` metres
        from it, trying the direction ``outward`` [rad] first."""
        cands, hw, hh = self.candidates([x], [y], clear, text, [outward])
        return self.take(cands[0], self.on_discs(cands, hw, hh)[0], hw, hh)


def place(z, texts: list[str], radius: float, font_px: float, mpp: float
          ) -> tuple[list[tuple[float, float]], Placer]:
    """The centre of each agent's label, for discs of ``radius`` at z[k] (metres), and the
    placer (to place more boxes around them)."""
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    placer = Placer(z, radius, font_px, mpp)
    if len(z) == 0:
        return [], placer
    dx, dy = (z - z.mean(axis=0)).T
    outward = np.where(np.hypot(dx, dy) > 1e-9, np.arctan2(dy, dx), math.pi / 4)
    out = []
    # the discs' part of the cost at once, for each length of text; the boxes' one by one
    for length in sorted({len(t) for t in texts}):
        ks = [k for k, t in enumerate(texts) if len(t) == length]
        cands, hw, hh = placer.candidates(z[ks, 0], z[ks, 1], radius, texts[ks[0]], outward[ks])
        hits = placer.on_discs(cands, hw, hh)
        for row, k in enumerate(ks):
            out.append((k, cands[row], hits[row], hw, hh))
    spots = {}
    for k, cands, hits, hw, hh in sorted(out, key=lambda e: e[0]):
        spots[k] = placer.take(cands, hits, hw, hh)
    return [spots[k] for k in range(len(z))], placer
