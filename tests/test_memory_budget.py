"""A fit of a stored material within the memory budget reads it once: PCA's projection and
LPCA's assignment take the tiles their first pass kept, with the same result."""

import numpy as np
import pytest
from click.testing import CliRunner

from btfcl.cli import main
from btfcl.io import open_btf, save_btf
from btfcl.models.driver import fit_model
from btfcl.models.fitter import LocalTiles
from btfcl.synth.render import synthesize


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("budget") / "stone.zarr"
    save_btf(synthesize("stone", 12, seed=5), path)
    return path


def counted_fit(store, monkeypatch, model: str, budget: int, **options):
    """The fit of the stored material and how many tiles were read from the store."""
    btf = open_btf(store)
    reads = []
    original = btf.source.read
    monkeypatch.setattr(btf.source, "read", lambda *a: reads.append(a) or original(*a))
    output = fit_model(model, btf, tile_shape=(4, 6), executor=LocalTiles(budget), **options)
    return output, len(reads), len(btf.tile_grid((4, 6)))


@pytest.mark.parametrize(("model", "options"), [("pca", {"components": 3}),
                                                ("lpca", {"clusters": 3, "components": 2})])
def test_a_material_within_the_budget_is_read_once(store, monkeypatch, model, options):
    kept, kept_reads, tiles = counted_fit(store, monkeypatch, model, 2**30, **options)
    streamed, streamed_reads, _ = counted_fit(store, monkeypatch, model, 0, **options)
    assert kept_reads == tiles and streamed_reads == 2 * tiles
    assert kept.manifest["fit"]["eps_avg"] == streamed.manifest["fit"]["eps_avg"]
    for name, texture in kept.textures.items():
        for a, b in zip(texture.arrays, streamed.textures[name].arrays, strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_material_over_the_budget_or_in_memory_is_not_kept(store, monkeypatch):
    _, reads, tiles = counted_fit(store, monkeypatch, "pca", open_btf(store).nbytes - 1,
                                  components=3)
    assert reads == 2 * tiles
    executor = LocalTiles(2**30)
    fit_model("pca", synthesize("stone", 8), executor=executor, components=2)
    assert not executor._kept          # an array in memory is read by slicing, not kept


def test_the_budget_option(store, tmp_path):
    def run(*args):
        return CliRunner().invoke(main, ["-q", "fit", str(store), "--model", "pca",
                                         "--components", "2", "-o", str(tmp_path / "out"),
                                         *args])

    assert run("--memory-budget", "512M").exit_code == 0
    assert run("--memory-budget", "0").exit_code == 0
    bad = run("--memory-budget", "lots")
    assert bad.exit_code != 0 and "expected a size such as 512M or 4G" in bad.output
    clustered = run("--memory-budget", "1G", "--cluster", "local:1")
    assert clustered.exit_code != 0 and "--memory-budget applies to a fit in this" in \
        clustered.output
