"""Storage precisions of fitted textures: their NumPy types, half-float rounding, signed
normalised 8-bit codes, and the rule that chooses among them."""

from __future__ import annotations

import numpy as np

from btfcl.core.errors import BtfclError

# texture precision -> element type (uint, uint16: integer textures such as cluster ids and
# direction lookups; snorm8: signed normalised 8-bit codes, k standing for k / 127 of the
# texture's scale)
DTYPES: dict[str, type[np.generic]] = {"half": np.float16, "float": np.float32,
                                       "uint": np.uint32, "uint16": np.uint16,
                                       "snorm8": np.int8}
# what an EXR file holds a texture of each precision in, where that differs (EXR has no
# 8- or 16-bit integers; its 32-bit integers and its half floats keep them exact)
FILE_DTYPES: dict[str, type[np.generic]] = {"uint16": np.uint32, "snorm8": np.float16}
CHOOSABLE = ("auto", "snorm8", "half", "float")   # what a fit's ``precision`` may ask for
KINDS = ("half", "float")               # the precisions a fit compares for "auto" by default
SNORM_MAX = 127                         # the largest signed normalised 8-bit code
HALF_MAX = 65504.0                      # the largest half float
HALF_TOLERANCE = 0.01                   # "auto" takes half when eps grows by at most 1%


def check_precision(precision: str) -> None:
    """BtfclError unless ``precision`` is one a fit accepts."""
    if precision not in CHOOSABLE:
        raise BtfclError(f"precision must be {', '.join(CHOOSABLE)}, got {precision!r}")


def snorm_codes(values: np.ndarray, scale: np.ndarray | float) -> np.ndarray:
    """Signed normalised 8-bit codes (int8) of ``values`` in a texture whose value 1 stands
    for ``scale`` (broadcast against ``values``; 0 where the scale is 0): rint(values / scale
    * 127), clamped to +-127 (``btfcl_round_snorm8`` in the kernels)."""
    scale = np.asarray(scale, np.float64)
    safe = np.where(scale > 0, scale, 1.0)
    codes = np.clip(np.rint(np.asarray(values, np.float64) / safe * SNORM_MAX),
                    -SNORM_MAX, SNORM_MAX)
    return np.where(scale > 0, codes, 0).astype(np.int8)


def snorm_values(codes: np.ndarray) -> np.ndarray:
    """What a GPU samples from signed normalised 8-bit codes: max(k / 127, -1), float64."""
    return np.maximum(np.asarray(codes, np.float64) / SNORM_MAX, -1.0)


def largest_magnitude(*arrays: np.ndarray) -> float:
    """The largest absolute value in ``arrays``, from their extremes: no temporary array as
    large as theirs (empty arrays count 0)."""
    return max((max(abs(float(a.max())), abs(float(a.min()))) for a in arrays if a.size),
               default=0.0)


def stored(values: np.ndarray, precision: str) -> np.ndarray:
    """``values`` as stored in a texture of ``precision``; half floats saturate at
    +-HALF_MAX instead of overflowing to infinity. The only array as large as ``values`` it
    makes is the result (the clip, where one is needed, goes slice by slice)."""
    values = np.asarray(values)
    out = np.empty(values.shape, DTYPES[precision])
    if precision == "half" and not largest_magnitude(values) <= HALF_MAX:
        for index in np.ndindex(values.shape[:1]):    # NaN stays NaN, as np.clip leaves it
            out[index] = np.clip(values[index], -HALF_MAX, HALF_MAX)
        return out
    out[...] = values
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
    """``values`` rounded to ``precision`` (half or float) and back to ``dtype``: what a
    decoder reads from the texture."""
    return stored(values, precision).astype(dtype)


def choose_precision(requested: str, eps: dict[str, float], fits_half: bool) -> str:
    """``requested``, or for "auto" the first of the compared precisions (the keys of
    ``eps``, fewest bytes first, "float" last) whose mean eps is at most HALF_TOLERANCE above
    float's, half only where every value fits a half float. ``eps`` holds the mean eps of
    the model stored in each precision the fit compares.

    BtfclError when half is requested for values beyond the half-float range, or a
    precision the model does not store.
    """
    check_precision(requested)
    if requested not in (*eps, "auto"):
        raise BtfclError(f"this model stores {', '.join(eps)} textures, not {requested}")
    if requested == "half" and not fits_half:
        raise BtfclError(f"the model's values exceed the half-float range (|x| > "
                         f"{HALF_MAX:g}); use --precision float or auto")
    if requested != "auto":
        return requested
    limit = (1 + HALF_TOLERANCE) * eps["float"] + 1e-12
    return next(kind for kind in eps if kind == "float" or
                (eps[kind] <= limit and (fits_half or kind != "half")))

