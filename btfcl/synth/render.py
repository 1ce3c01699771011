"""Render synthetic BTFs of the procedural materials on OpenCL (``kernels/synth.cl``).

Three passes: ``shadow_map`` computes each light's soft visibility over the map grid once;
then, one view at a time, ``trace_views`` finds per texel where the view ray first meets the
height field and the surface there, and ``shade`` evaluates the BRDF with the light cosine.
Memory holds one view's (L, H, W, 3) slab beside the output.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
import pyopencl as cl
from tqdm import tqdm

from btfcl import __version__
from btfcl.compute.device import Device, get_device
from btfcl.core.btf import Btf
from btfcl.core.directions import DirectionSet, ubo2003
from btfcl.core.errors import BtfclError
from btfcl.synth.materials import MaterialMaps, material_maps

TRACE_STEP = 0.5      # march step, in map cells
BISECTIONS = 10       # refinements of a view ray's crossing
MAX_STEPS = 4096      # march length cap (directions within about 0.5 degrees of the horizon)
PENUMBRA = 12.0       # 1 / tan(penumbra angle): soft shadow edges about 5 degrees wide
MAX_SIZE = 4096


def build_options(maps: MaterialMaps) -> dict:
    """The ``-D`` constants of ``synth.cl`` for these maps."""
    return {"GRID": maps.resolution, "TRACE_STEP": TRACE_STEP, "BISECTIONS": BISECTIONS,
            "MAX_STEPS": MAX_STEPS, "PENUMBRA": PENUMBRA}


def packed_params(maps: MaterialMaps) -> np.ndarray:
    """BRDF parameters as float8 per grid sample: (rho_d rgb, f0 rgb, alpha, 0)."""
    g = maps.resolution
    packed = np.zeros((g, g, 8), dtype=np.float32)
    packed[..., 0:3] = maps.diffuse
    packed[..., 3:6] = maps.specular
    packed[..., 6] = maps.roughness
    return packed


def _float4(vectors: np.ndarray) -> np.ndarray:
    out = np.zeros((len(vectors), 4), dtype=np.float32)
    out[:, :3] = vectors
    return out


def check_size(size: int) -> None:
    if not 1 <= size <= MAX_SIZE:
        raise BtfclError(f"size must be between 1 and {MAX_SIZE} texels, got {size}")


def render_views(maps: MaterialMaps, size: int, views: DirectionSet, lights: DirectionSet,
                 write: Callable[[int, np.ndarray], None], device: Device | None = None,
                 progress: bool = False) -> None:
    """Render every view and pass ``write(view, slab)`` float32 slabs of shape (L, H, W, 3)."""
    check_size(size)
    device = device or get_device()
    slab_bytes = len(lights) * size * size * 3 * 4
    if slab_bytes > device.cl_device.max_mem_alloc_size:
        raise BtfclError(
            f"one view of {size} x {size} texels and {len(lights)} lights takes "
            f"{slab_bytes / 2**30:.1f} GiB, more than {device.info.name} allocates at once "
            f"({device.cl_device.max_mem_alloc_size / 2**30:.1f} GiB); use a smaller size"
        )
    program = device.program("synth", build_options(maps))
    trace_views, shadow_map, shade = (cl.Kernel(program, k)
                                      for k in ("trace_views", "shadow_map", "shade"))
    mf = cl.mem_flags
    ctx, queue = device.context, device.queue
    texels, nv, nl, g = size * size, len(views), len(lights), maps.resolution

    def upload(array):
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR,
                         hostbuf=np.ascontiguousarray(array, dtype=np.float32))

    height = upload(maps.height)
    params = upload(packed_params(maps))
    view_buf, light_buf = upload(_float4(views.vectors)), upload(_float4(lights.vectors))
    surface = cl.Buffer(ctx, mf.READ_WRITE, size=texels * 12 * 4)
    visibility = cl.Buffer(ctx, mf.READ_WRITE, size=nl * g * g * 4)
    out = cl.Buffer(ctx, mf.WRITE_ONLY, size=nl * texels * 3 * 4)
    relief = np.float32(maps.relief)
    device.launch(shadow_map, (g * g, nl), height, light_buf, relief, visibility, scalar=True)
    slab = np.empty((nl, size, size, 3), dtype=np.float32)
    for v in tqdm(range(nv), desc="rendering views", unit="view", disable=not progress,
                  leave=False):
        device.launch(trace_views, (texels,), height, params, view_buf, np.int32(v),
                      np.int32(size), relief, surface, scalar=True)
        device.launch(shade, (texels, nl), surface, visibility, view_buf, light_buf,
                      np.int32(v), np.int32(size), np.float32(maps.ambient), out, scalar=True)
        cl.enqueue_copy(queue, slab, out)
        write(v, slab)


def synthesize(name: str, size: int = 64, views: DirectionSet | None = None,
               lights: DirectionSet | None = None, seed: int = 0,
               device: Device | None = None, progress: bool = False) -> Btf:
    """A synthetic BTF of a named material, held in memory.

    Parameters
    ----------
    name : str
        ``fabric``, ``stone``, ``metal`` or ``leather``
        (:func:`btfcl.synth.materials.material_names`).
    size : int
        Texels per side; the material's period spans the texture once.
    views, lights : DirectionSet, optional
        Default: the UBO2003 sampling for both.
    seed : int
        Seed of the material's maps; the same seed gives the same BTF.

    Returns
    -------
    Btf
        Linear RGB, cosine included, values around 0..1 with specular peaks above.
    """
    views = views or ubo2003()
    lights = lights or views
    check_size(size)
    needed = len(views) * len(lights) * size * size * 3 * 4
    available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    if needed > 0.8 * available:
        raise BtfclError(
            f"{size} x {size} texels with {len(views)} x {len(lights)} directions take "
            f"{needed / 2**30:.1f} GiB, more than the {available / 2**30:.1f} GiB of free "
            "memory; write to a chunked store instead (btfcl synth ... -o NAME.zarr)"
        )
    maps = material_maps(name, seed)
    data = np.empty((len(views), len(lights), size, size, 3), dtype=np.float32)

    def write(v: int, slab: np.ndarray) -> None:
        data[v] = slab

    render_views(maps, size, views, lights, write, device, progress)
    return Btf.from_array(data, views, lights, provenance=provenance(name, size, seed))


def provenance(name: str, size: int, seed: int) -> dict:
    """What a synthetic BTF records about its origin."""
    return {"format": "synthetic", "material": name, "size": size, "seed": seed,
            "btfcl_version": __version__}
