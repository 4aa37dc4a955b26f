"""Drawings of the harbour, the berth and the hull with matplotlib (Agg, no screen needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from dockxai.simulation.harbour import Harbour  # noqa: E402


def draw_harbour(ax, harbour: Harbour, berth: np.ndarray) -> None:
    """Draw land, water, quay and the berth's hull outline on `ax` in (east, north) axes (m).

    The harbour frame has x north and y east, so y is drawn on the horizontal axis.
    """
    water = harbour.water
    ax.set_facecolor("#cdbf9e")  # land
    ax.add_patch(Polygon(water[:, ::-1], closed=True, facecolor="#bfe0f5", edgecolor="#6b5b3e", linewidth=1.5))
    ax.plot(water[:2, 1], water[:2, 0], color="#3d3d3d", linewidth=3, label="quay")
    berth_hull = harbour.hull_corners(np.asarray(berth, dtype=float)[None, :])[0]
    ax.add_patch(Polygon(berth_hull[:, ::-1], closed=True, fill=False, edgecolor="#2a9d3a", linestyle="--", label="berth"))
    margin = 40.0
    ax.set_xlim(water[:, 1].min() - margin, water[:, 1].max() + margin)
    ax.set_ylim(water[:, 0].min() - margin, water[:, 0].max() + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")


def draw_hull(ax, harbour: Harbour, eta: np.ndarray, **style) -> None:
    """Draw the hull outline at pose eta = (x, y, psi)."""
    corners = harbour.hull_corners(np.asarray(eta, dtype=float)[None, :])[0]
    ax.add_patch(Polygon(corners[:, ::-1], closed=True, **({"facecolor": "#d1495b", "edgecolor": "black"} | style)))


def render_rgb(harbour: Harbour, eta: np.ndarray, berth: np.ndarray, size: int = 480) -> np.ndarray:
    """An (size, size, 3) uint8 picture of the harbour with the vessel at eta."""
    figure, ax = plt.subplots(figsize=(size / 100, size / 100), dpi=100)
    draw_harbour(ax, harbour, berth)
    draw_hull(ax, harbour, eta)
    figure.tight_layout()
    figure.canvas.draw()
    image = np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()
    plt.close(figure)
    return image
