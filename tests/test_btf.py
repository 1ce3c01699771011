import numpy as np
import pytest

from btfcl import Btf
from btfcl.core.errors import ShapeError
from tests.conftest import random_btf, random_directions


@pytest.mark.parametrize("shape", [(13, 11), (1, 17), (7, 1), (2, 2)])
@pytest.mark.parametrize("tile", [(1, 1), (4, 3), (5, 100), (100, 100)])
def test_tiles_cover_every_texel_once_whatever_the_tile_size(rng, shape, tile):
    btf = random_btf(rng, 3, 4, *shape)
    rebuilt = np.full(btf.shape, np.nan, dtype=np.float32)
    count = np.zeros(shape, dtype=int)
    for t in btf.tiles(tile):
        assert t.data.shape[2] <= tile[0] and t.data.shape[3] <= tile[1]
        rebuilt[:, :, t.rows, t.cols] = t.data
        count[t.rows, t.cols] += 1
    assert np.all(count == 1)
    np.testing.assert_array_equal(rebuilt, btf.to_array())


def test_default_tile_shape_respects_the_budget(rng):
    btf = random_btf(rng, 8, 9, 40, 30)
    per_texel = 8 * 9 * 3 * 4
    for budget in (per_texel, 10 * per_texel, 100 * per_texel, 10**9):
        rows, cols = btf.default_tile_shape(budget)
        assert rows * cols * per_texel <= max(budget, per_texel)
        assert 1 <= rows <= 40 and 1 <= cols <= 30


def test_shape_errors(rng):
    views, lights = random_directions(rng, 3), random_directions(rng, 4)
    with pytest.raises(ShapeError, match="3 views x 5 lights but the direction sets have 3 "
                                          "views and 4 lights"):
        Btf.from_array(np.zeros((3, 5, 2, 2, 3)), views, lights)
    with pytest.raises(ShapeError, match=r"\(V, L, H, W, 3\)"):
        Btf.from_array(np.zeros((3, 4, 2, 2)), views, lights)
    with pytest.raises(ShapeError, match="empty axis"):
        Btf.from_array(np.zeros((3, 4, 0, 2, 3)), views, lights)
    with pytest.raises(ShapeError, match="positive"):
        random_btf(rng).tile_grid((0, 3))
