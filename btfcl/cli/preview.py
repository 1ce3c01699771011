"""Pictures of a BTF for people: tone-mapped single images and contact sheets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from PIL import Image

from btfcl.core.atomic import atomic_output
from btfcl.core.btf import Btf
from btfcl.core.colorspace import linear_to_srgb, luminance
from btfcl.core.errors import BtfclError, DirectionError
from btfcl.io.images import write_exr

WHITE_QUANTILE = 0.99
WHITE_LEVEL = 0.8


def auto_exposure(images: list[np.ndarray]) -> float:
    """Factor that maps the 99th percentile of luminance over ``images`` to 0.8."""
    y = np.concatenate([luminance(np.asarray(i, dtype=np.float64)).ravel() for i in images])
    white = float(np.quantile(y, WHITE_QUANTILE)) if y.size else 0.0
    return WHITE_LEVEL / white if white > 0 else 1.0


def tonemap(image: np.ndarray, exposure: float) -> np.ndarray:
    """Linear RGB (H, W, 3) times ``exposure``, clipped and sRGB-encoded to uint8."""
    return np.round(linear_to_srgb(np.asarray(image) * exposure) * 255).astype(np.uint8)


def direction_index(spec: str, directions, what: str) -> int:
    """An index from ``"N"`` or ``"theta,phi"`` (degrees, within 0.5 degrees of a measured one)."""
    text = spec.strip()
    if text.lstrip("-").isdigit():
        index = int(text)
        if not 0 <= index < len(directions):
            raise DirectionError(f"{what} index {index} out of range 0..{len(directions) - 1}")
        return index
    try:
        theta, phi = (float(part) for part in text.split(","))
    except ValueError:
        raise DirectionError(
            f"{what} {spec!r}: give an index or 'theta,phi' in degrees"
        ) from None
    return directions.find(theta, phi, tol_deg=0.5)


IMAGE_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG"}
FIGURE_FORMATS = {".png": "png", ".jpg": "jpg", ".jpeg": "jpg", ".pdf": "pdf", ".svg": "svg"}


def _format(path: str | Path, formats: dict) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in formats:
        raise BtfclError(f"{path}: write images as {', '.join(formats)}")
    return formats[suffix]


def _write_image(path: str | Path, rgb8: np.ndarray) -> None:
    image_format = _format(path, IMAGE_FORMATS)
    with atomic_output(path) as temporary:
        Image.fromarray(rgb8).save(temporary, format=image_format)


def _check_exposure(exposure: float | None) -> None:
    if exposure is not None and not (np.isfinite(exposure) and exposure > 0):
        raise BtfclError(f"exposure must be a positive number, got {exposure}")


def save_image(btf: Btf, view: int, light: int, path: str | Path,
               exposure: float | None = None) -> float:
    """Write the tone-mapped texture for one (view, light) pair; returns the exposure used."""
    _check_exposure(exposure)
    _format(path, IMAGE_FORMATS)
    image = btf.image(view, light)
    exposure = exposure or auto_exposure([image])
    _write_image(path, tonemap(image, exposure))
    return exposure


def default_pairs(btf: Btf) -> list[tuple[int, int]]:
    """A 3 x 4 grid of (view, light) pairs: views near theta 0, 45, 75 at phi 0; lights at
    the pole, in the mirror direction, grazing from the viewer's side, and from the side."""
    views = [btf.views.nearest(_vector(theta, 0.0)) for theta in (0.0, 45.0, 75.0)]
    pairs = []
    for v in views:
        mirror = (max(float(btf.views.theta_deg[v]), 30.0), btf.views.phi_deg[v] + 180.0)
        for theta, phi in ((0.0, 0.0), mirror, (75.0, 0.0), (60.0, 90.0)):
            pairs.append((v, btf.lights.nearest(_vector(theta, phi))))
    return pairs


def _vector(theta_deg: float, phi_deg: float) -> np.ndarray:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def save_contact_sheet(btf: Btf, path: str | Path,
                       pairs: list[tuple[int, int]] | None = None,
                       exposure: float | None = None, columns: int = 4) -> float:
    """Write a labelled grid of (view, light) images with one common exposure."""
    _check_exposure(exposure)
    figure_format = _format(path, FIGURE_FORMATS)
    pairs = pairs or default_pairs(btf)
    if not pairs:
        raise BtfclError("a contact sheet needs at least one (view, light) pair")
    images = [btf.image(v, li) for v, li in pairs]
    exposure = exposure or auto_exposure(images)
    rows = -(-len(pairs) // columns)
    figure = Figure(figsize=(2.4 * columns, 2.6 * rows))
    axes = figure.subplots(rows, columns, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (v, li), image in zip(axes.ravel(), pairs, images, strict=False):
        ax.imshow(tonemap(image, exposure), interpolation="nearest")
        ax.set_title(
            f"view {btf.views.theta_deg[v]:g}°/{btf.views.phi_deg[v]:g}°\n"
            f"light {btf.lights.theta_deg[li]:g}°/{btf.lights.phi_deg[li]:g}°", fontsize=8)
    figure.suptitle(f"{btf.provenance.get('material', btf.provenance.get('path', 'BTF'))}"
                    f" — exposure x{exposure:.3g}", fontsize=9)
    figure.tight_layout()
    with atomic_output(path) as temporary:
        figure.savefig(temporary, dpi=100, format=figure_format)
    return exposure


def save_error_map(eps_map: np.ndarray, path: str | Path, title: str = "eps per texel") -> None:
    """Write the per-texel error as an image: ``.exr`` (float) or ``.png`` (colour scale)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        with atomic_output(path) as temporary:
            write_exr(temporary, np.repeat(eps_map[..., None], 3, axis=2))
        return
    if suffix == ".npy":
        with atomic_output(path) as temporary, open(temporary, "wb") as handle:
            np.save(handle, eps_map)
        return
    if suffix != ".png":
        raise BtfclError(f"{path}: error maps are written as .png, .exr or .npy")
    figure = Figure(figsize=(5, 4.2))
    ax = figure.subplots()
    shown = ax.imshow(eps_map, cmap="viridis", interpolation="nearest")
    figure.colorbar(shown, ax=ax, label="eps (mean RGB error norm)")
    ax.set_title(f"{title}: avg {eps_map.mean():.4g}, max {eps_map.max():.4g}", fontsize=9)
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    figure.tight_layout()
    with atomic_output(path) as temporary:
        figure.savefig(temporary, dpi=100, format="png")


def save_comparison(columns: dict[str, Btf], pairs: list[tuple[int, int]],
                    path: str | Path, exposure: float | None = None) -> float:
    """A grid with one row per (view, light) pair and one column per BTF (for example the
    data and models fitted to it), all tone-mapped with one exposure."""
    _check_exposure(exposure)
    figure_format = _format(path, FIGURE_FORMATS)
    names = list(columns)
    first = columns[names[0]]
    images = [[columns[name].image(v, li) for name in names] for v, li in pairs]
    exposure = exposure or auto_exposure([row[0] for row in images])
    figure = Figure(figsize=(2.3 * len(names), 2.3 * len(pairs) + 0.4))
    axes = figure.subplots(len(pairs), len(names), squeeze=False)
    for r, (v, li) in enumerate(pairs):
        for c, name in enumerate(names):
            ax = axes[r, c]
            ax.imshow(tonemap(images[r][c], exposure), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(name, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"v {first.views.theta_deg[v]:g}°/{first.views.phi_deg[v]:g}°\n"
                              f"l {first.lights.theta_deg[li]:g}°/"
                              f"{first.lights.phi_deg[li]:g}°", fontsize=8)
    figure.tight_layout()
    with atomic_output(path) as temporary:
        figure.savefig(temporary, dpi=100, format=figure_format)
    return exposure
