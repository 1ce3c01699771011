"""Storage precisions of fitted textures: their NumPy types, half-float rounding, signed
normalised 8-bit codes, shared-exponent RGB (RGB9E5), and the rule that chooses among them."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from btfcl.core.errors import BtfclError
from btfcl.core.threads import assign

# texture precision -> element type (uint, uint16: integer textures such as cluster ids and
# direction lookups; snorm8: signed normalised 8-bit codes, k standing for k / 127 of the
# texture's scale; rgb9e5: RGB in GL's shared-exponent format, 4 bytes a texel on the GPU,
# held in memory and in EXR files as the half floats it decodes to, which are exact)
DTYPES: dict[str, type[np.generic]] = {"half": np.float16, "float": np.float32,
                                       "uint": np.uint32, "uint16": np.uint16,
                                       "snorm8": np.int8, "rgb9e5": np.float16}
# what an EXR file holds a texture of each precision in, where that differs (EXR has no
# 8- or 16-bit integers; its 32-bit integers and its half floats keep them exact)
FILE_DTYPES: dict[str, type[np.generic]] = {"uint16": np.uint32, "snorm8": np.float16}
CHOOSABLE = ("auto", "snorm8", "rgb9e5", "half", "float")   # what a fit may ask for
KINDS = ("half", "float")               # the precisions a fit compares for "auto" by default
SNORM_KINDS = ("snorm8", "half", "float")   # those of models with 8-bit data (PCA, LPCA)
SNORM_MAX = 127                         # the largest signed normalised 8-bit code
HALF_MAX = 65504.0                      # the largest half float
RGB9E5_MANTISSA, RGB9E5_BIAS = 9, 15    # bits of each channel's mantissa, exponent bias
RGB9E5_MAX = 65408.0                    # the largest RGB9E5 channel: 511/512 * 2^16
RGB9E5_BLOCK = 2**18                    # RGB triples rounded at a time (float64 temporaries)
HALF_TOLERANCE = 0.01                   # "auto" takes half when eps grows by at most 1%
HALF_RANGED = ("half", "rgb9e5")        # precisions that saturate at about HALF_MAX


def check_precision(precision: str) -> None:
    """BtfclError unless ``precision`` is one a fit accepts."""
    if precision not in CHOOSABLE:
        raise BtfclError(f"precision must be {', '.join(CHOOSABLE)}, got {precision!r}")


def snorm_multipliers(scale: np.ndarray | float) -> np.ndarray:
    """The float32 factors 127 / ``scale`` that turn values into signed normalised 8-bit
    codes (0 where the scale is 0; float32's largest for a scale below 127 / that, 3.7e-37,
    whose codes then stay short of +-127). The PCA projection kernel gets these very
    numbers, so that its codes and :func:`snorm_codes`' agree to the bit, ties included."""
    scale = np.asarray(scale, np.float64)
    factor = np.where(scale > 0, SNORM_MAX / np.where(scale > 0, scale, 1.0), 0.0)
    return np.minimum(factor, np.finfo(np.float32).max).astype(np.float32)


def snorm_codes(values: np.ndarray, scale: np.ndarray | float) -> np.ndarray:
    """Signed normalised 8-bit codes (int8) of ``values`` in a texture whose value 1 stands
    for ``scale`` (broadcast against ``values``; 0 where the scale is 0): rint(values *
    :func:`snorm_multipliers`) in float32, clamped to +-127, as ``btfcl_round_snorm8`` in
    the kernels rounds them."""
    multipliers = snorm_multipliers(scale)
    # beyond float32: clamped like the rest; infinity times a scale of 0: code 0 below
    with np.errstate(over="ignore", invalid="ignore"):
        product = np.asarray(values, np.float32) * multipliers
    codes = np.clip(np.rint(product), -SNORM_MAX, SNORM_MAX)
    return np.where(multipliers > 0, codes, 0).astype(np.int8)


def snorm_values(codes: np.ndarray, dtype: npt.DTypeLike = np.float64) -> np.ndarray:
    """What a GPU samples from signed normalised 8-bit codes: max(k / 127, -1), in
    ``dtype``."""
    return np.maximum(np.asarray(codes, dtype) / SNORM_MAX, -1.0)


def texel_bytes(precision: str, channels: int) -> int:
    """Bytes one texel of ``channels`` channels takes on the GPU in ``precision``."""
    if precision == "rgb9e5":
        if channels != 3:
            raise BtfclError(f"rgb9e5 textures hold RGB, not {channels} channels")
        return 4
    return np.dtype(DTYPES[precision]).itemsize * channels


def _rgb9e5_parts(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 9-bit mantissas (..., 3), each texel's biased shared exponent (..., 1) and its
    step (..., 1) of ``rgb`` clamped to [0, RGB9E5_MAX] (NaN to 0), by the OpenGL 4.6
    specification's encoding (section 8.5.2)."""
    clamped = np.clip(np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0), 0, RGB9E5_MAX)
    largest = clamped.max(-1, keepdims=True)
    floor_log2 = np.frexp(largest)[1] - 1                      # floor(log2(x)) for x > 0
    exponent = np.maximum(-RGB9E5_BIAS - 1, np.where(largest > 0, floor_log2, -99)) \
        + 1 + RGB9E5_BIAS
    step = np.ldexp(1.0, exponent - RGB9E5_BIAS - RGB9E5_MANTISSA)
    carry = np.floor(largest / step + 0.5) == 2**RGB9E5_MANTISSA   # rounds up to 2^9
    exponent, step = exponent + carry, np.where(carry, 2 * step, step)
    return np.floor(clamped / step + 0.5), exponent, step


def rgb9e5_values(rgb: np.ndarray) -> np.ndarray:
    """What a GPU samples from ``rgb`` (..., 3) stored as RGB9E5: each channel clamped to
    [0, RGB9E5_MAX] (NaN to 0) and rounded to a 9-bit mantissa of the texel's shared
    exponent; float64."""
    mantissas, _, step = _rgb9e5_parts(rgb)
    return mantissas * step


def rgb9e5_words(rgb: np.ndarray) -> np.ndarray:
    """``rgb`` (..., 3) packed as GL_UNSIGNED_INT_5_9_9_9_REV words (..., 1), uint32: red in
    bits 0-8, green 9-17, blue 18-26, the exponent 27-31."""
    mantissas, exponent, _ = _rgb9e5_parts(rgb)
    shifts = np.array([0, 9, 18], np.uint32)
    words = (mantissas.astype(np.uint32) << shifts).sum(-1, keepdims=True, dtype=np.uint32)
    return words | (exponent.astype(np.uint32) << np.uint32(27))


def largest_magnitude(*arrays: np.ndarray) -> float:
    """The largest absolute value in ``arrays``, from their extremes: no temporary array as
    large as theirs (empty arrays count 0)."""
    return max((max(abs(float(a.max())), abs(float(a.min()))) for a in arrays if a.size),
               default=0.0)


def stored(values: np.ndarray, precision: str) -> np.ndarray:
    """``values`` as stored in a texture of ``precision``; half floats saturate at
    +-HALF_MAX instead of overflowing to infinity; rgb9e5 rounds RGB triples (the last
    axis) as :func:`rgb9e5_values`. The only array as large as ``values`` it makes is the
    result (the clip, where one is needed, goes slice by slice)."""
    values = np.asarray(values)
    out = np.empty(values.shape, DTYPES[precision])
    if precision == "rgb9e5":               # RGB triples a block at a time
        flat, rgb = out.reshape(-1, 3), values.reshape(-1, 3)
        for start in range(0, len(rgb), RGB9E5_BLOCK):
            flat[start:start + RGB9E5_BLOCK] = rgb9e5_values(rgb[start:start + RGB9E5_BLOCK])
        return out
    if precision == "half" and not largest_magnitude(values) <= HALF_MAX:
        for index in np.ndindex(values.shape[:1]):    # NaN stays NaN, as np.clip leaves it
            out[index] = np.clip(values[index], -HALF_MAX, HALF_MAX)
        return out
    assign(out, values)
    return out


def data_values(values: np.ndarray, half: bool, where: str) -> np.ndarray:
    """BTF data as a file stores it: float32, or with ``half`` float16; BtfclError naming
    ``where`` when a finite value exceeds the half-float range (it would become infinite;
    NaN and infinite values pass as they are)."""
    values = np.asarray(values)
    if half:
        finite = np.abs(values[np.isfinite(values)])
        if finite.size and finite.max() > HALF_MAX:
            raise BtfclError(f"{where}: values up to {finite.max():.6g} exceed the half-float "
                             f"range ({HALF_MAX:g}); store float32 (without --half)")
    return values.astype(np.float16 if half else np.float32, copy=False)


def as_stored(values: np.ndarray, precision: str,
              dtype: type[np.floating] = np.float64) -> np.ndarray:
    """``values`` rounded to ``precision`` (rgb9e5, half or float) and back to ``dtype``:
    what a decoder reads from the texture."""
    return stored(values, precision).astype(dtype)


def choose_precision(requested: str, eps: dict[str, float], fits_half: bool,
                     half_ranged: tuple[str, ...] = HALF_RANGED) -> str:
    """``requested``, or for "auto" the first of the compared precisions (the keys of
    ``eps``, fewest bytes first, "float" last) whose mean eps is at most HALF_TOLERANCE above
    float's, the ``half_ranged`` ones (those that store some values in half floats or
    RGB9E5) only where every value fits a half float. ``eps`` holds the mean eps of the
    model stored in each precision the fit compares.

    BtfclError when a half-ranged precision is requested for values beyond the half-float
    range, or a precision the model does not store.
    """
    check_precision(requested)
    if requested not in (*eps, "auto"):
        raise BtfclError(f"this model stores {', '.join(eps)} textures, not {requested}")
    if requested in half_ranged and not fits_half:
        raise BtfclError(f"the model's values exceed the half-float range (|x| > "
                         f"{HALF_MAX:g}); use --precision float or auto")
    if requested != "auto":
        return requested
    limit = (1 + HALF_TOLERANCE) * eps["float"] + 1e-12
    return next(kind for kind in eps if kind == "float" or
                (eps[kind] <= limit and (fits_half or kind not in half_ranged)))

