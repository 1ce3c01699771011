"""Local PCA: the OpenCL assignment against float64, the Lloyd fit, export and decoding."""

import itertools

import numpy as np
import pytest

from btfcl import Btf
from btfcl.compute.gemm import Gemm
from btfcl.core.errors import BtfclError
from btfcl.core.metrics import evaluate
from btfcl.models import fit_model, get_spec, load_model, lpca, lpca_reference
from btfcl.output.model import write_model
from tests.conftest import random_directions


def random_clusters(rng, clusters, dim, components):
    means = rng.normal(size=(clusters, dim)).astype(np.float32)
    bases = np.stack([np.linalg.qr(rng.normal(size=(dim, components)))[0]
                      for _ in range(clusters)]).astype(np.float32)
    return means, bases


def clustered_btf(rng, clusters=3, components=2, views=3, lights=4, height=9, width=10,
                  noise=1e-3) -> tuple[Btf, np.ndarray]:
    """Texels drawn from ``clusters`` affine subspaces of dimension ``components``."""
    dim = views * lights * 3
    means = rng.uniform(0.5, 2.0, (clusters, dim))
    bases = [np.linalg.qr(rng.normal(size=(dim, components)))[0] for _ in range(clusters)]
    label = rng.integers(0, clusters, height * width)
    label[:clusters] = np.arange(clusters)          # every cluster has texels
    x = np.stack([means[k] + bases[k] @ rng.normal(0, 0.3, components) for k in label])
    x += rng.normal(0, noise, x.shape)
    data = x.reshape(height, width, views, lights, 3).transpose(2, 3, 0, 1, 4)
    btf = Btf.from_array(data, random_directions(rng, views, "views"),
                         random_directions(rng, lights, "lights"))
    return btf, label.reshape(height, width)


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    pairs = set(zip(a.ravel().tolist(), b.ravel().tolist(), strict=True))
    return len(pairs) == len(set(a.ravel().tolist())) == len(set(b.ravel().tolist()))


@pytest.mark.parametrize(("n", "dim", "clusters", "components"),
                         [(1, 8, 1, 1), (37, 13, 3, 2), (200, 120, 7, 5)])
def test_assignment_kernel_matches_float64(rng, n, dim, clusters, components, device):
    means, bases = random_clusters(rng, clusters, dim, components)
    x = (means[rng.integers(0, clusters, n)] + rng.normal(0, 0.5, (n, dim))).astype(np.float32)
    cluster, error, coefficients = lpca.Assigner(Gemm(device), means, bases)(x)
    ref_cluster, ref_error, ref_coefficients = lpca_reference.assign(
        x.astype(np.float64), means.astype(np.float64), bases.astype(np.float64))
    # float32 expansion of the error: accurate to ~1e-6 of |x|^2 (the kernel's comment)
    scale = np.einsum("nd,nd->n", x, x).max()
    agree = cluster == ref_cluster
    assert agree.mean() >= 0.99        # a texel may switch only between near-tied clusters
    np.testing.assert_allclose(error, ref_error, atol=1e-5 * scale)
    np.testing.assert_allclose(coefficients[agree], ref_coefficients[agree], atol=1e-4,
                               rtol=1e-4)


def test_fit_recovers_clusters_and_matches_the_float64_reference(rng):
    btf, label = clustered_btf(rng)
    output = fit_model("lpca", btf, clusters=3, components=2, training_texels=0, seed=5,
                      precision="float", tile_shape=(4, 4))
    fit = output.manifest["fit"]
    ids = output.textures["clusters"].arrays[0][0, :9, :10, 0]
    assert same_partition(ids, label)
    assert fit["eps_avg"] < 0.01                      # noise 1e-3 per value, 36 values
    x = lpca.texel_vectors(btf.to_array()).astype(np.float64)
    x -= x.mean(axis=0)
    rng_ref = np.random.default_rng(5)
    rng_ref.choice(90, 90, replace=False)             # the fit's draw of the training set
    _, _, history = lpca_reference.fit(x, 3, 2, rng=rng_ref)
    # the objective sits at the noise floor (3e-5); the float32 error expansion resolves
    # about 1e-6 of |x|^2 there
    floor = 1e-6 * np.einsum("nd,nd->n", x, x).mean()
    assert abs(fit["objective"][-1] - history[-1]) <= 1e-3 * history[-1] + floor


def test_lloyd_never_raises_the_error(rng):
    btf, _ = clustered_btf(rng, clusters=6, components=3, height=12, width=12, noise=0.2)
    history = fit_model("lpca", btf, clusters=4, components=2, training_texels=0, iterations=15,
                       tolerance=0.0).manifest["fit"]["objective"]
    assert len(history) >= 2          # stops early only at an exact fixed point
    assert all(b <= a * (1 + 1e-5) for a, b in itertools.pairwise(history))


def test_decoded_output_matches_the_fit_and_is_repeatable(rng, tmp_path):
    btf, _ = clustered_btf(rng, clusters=4, noise=0.05)
    output = fit_model("lpca", btf, clusters=4, components=2, training_texels=60, seed=3)
    write_model(output, tmp_path / "m")
    model = load_model(tmp_path / "m")
    report = evaluate(model.btf(), btf, ciede2000=False)
    assert report.eps_avg == pytest.approx(output.manifest["fit"]["eps_avg"], rel=1e-5)
    again = fit_model("lpca", btf, clusters=4, components=2, training_texels=60, seed=3)
    np.testing.assert_array_equal(again.textures["clusters"].arrays[0],
                                  output.textures["clusters"].arrays[0])
    np.testing.assert_array_equal(again.textures["bases"].arrays[0],
                                  output.textures["bases"].arrays[0])
    tiled = fit_model("lpca", btf, clusters=4, components=2, training_texels=60, seed=3,
                     tile_shape=(2, 3))
    np.testing.assert_array_equal(tiled.textures["clusters"].arrays[0],
                                  output.textures["clusters"].arrays[0])
    assert tiled.manifest["fit"]["eps_avg"] == pytest.approx(
        output.manifest["fit"]["eps_avg"], rel=1e-4)


def test_8_bit_bases_decode_as_the_fit_measured(rng, tmp_path):
    """snorm8: the bases as codes of their largest magnitude (an independent NumPy
    quantization here), the weights times those scales in half floats, the means in half
    floats; the decoder and the fit's own error agree, and the codes span +-127."""
    btf, _ = clustered_btf(rng, clusters=4, noise=0.05)
    options = {"clusters": 4, "components": 2, "training_texels": 60, "seed": 3}
    output = fit_model("lpca", btf, precision="snorm8", **options)
    exact = fit_model("lpca", btf, precision="float", **options)
    fit = output.manifest["fit"]
    assert fit["precision"] == "snorm8"
    textures = output.textures
    assert textures["bases"].precision == "snorm8" and textures["bases"].arrays[0].dtype == np.int8
    assert textures["weights"].precision == textures["means"].precision == "half"
    nv, nl = btf.shape[:2]
    table = exact.textures["bases"]
    bases = table.layout.unpack(table.arrays[0]).reshape(4, 2, nv * nl * 3).astype(np.float64)
    scales = np.abs(bases).max(-1)                                          # (K, C)
    codes = output.textures["bases"].layout.unpack(textures["bases"].arrays[0])
    expected = np.clip(np.rint(bases / scales[..., None] * 127), -127, 127)
    np.testing.assert_array_equal(codes.reshape(expected.shape), expected)
    assert np.abs(codes).max() == 127
    everywhere = slice(0, btf.height), slice(0, btf.width)

    def slot(out, name):
        texture = out.textures[name]
        return texture.layout.get(texture.arrays, 0, *everywhere).astype(np.float64)

    ids = slot(output, "clusters")[..., 0].astype(np.int64)
    np.testing.assert_allclose(slot(output, "weights")[..., :2],
                               slot(exact, "weights")[..., :2] * scales[ids], rtol=1e-3)
    write_model(output, tmp_path / "m")
    report = evaluate(load_model(tmp_path / "m").btf(), btf, ciede2000=False)
    assert report.eps_avg == pytest.approx(fit["eps_avg"], rel=1e-5)
    assert 0.99 * fit["as_float"]["eps_avg"] <= fit["eps_avg"] < 1.5 * fit["as_float"]["eps_avg"]


def test_more_clusters_than_distinct_texels(rng):
    distinct = rng.uniform(0, 1, (3, 3, 3, 3))
    data = np.stack([distinct[i % 3] for i in range(12)], axis=2).reshape(3, 3, 3, 4, 3)
    btf = Btf.from_array(data, random_directions(rng, 3), random_directions(rng, 3))
    output = fit_model("lpca", btf, clusters=6, components=1, training_texels=0, iterations=5)
    fit = output.manifest["fit"]
    assert fit["reseeded_clusters"] >= 1
    assert fit["eps_max"] < 1e-5
    for texture in output.textures.values():
        for array in texture.arrays:
            assert np.all(np.isfinite(array.astype(np.float64)))


def test_paper_storage_counts():
    counts = get_spec("lpca").storage({"clusters": 32, "components": 8},
                                      (81, 81, 256, 256, 3))
    assert round(counts["paper_values_per_texel"], 1) == 85.9
    assert round(counts["paper_bytes_per_texel"], 1) == 170.8


def test_bad_parameters(rng):
    btf, _ = clustered_btf(rng)
    with pytest.raises(BtfclError, match="need at least as many training texels"):
        fit_model("lpca", btf, clusters=20, components=2, training_texels=10)
    with pytest.raises(BtfclError, match="exceed the 36 values per texel"):
        fit_model("lpca", btf, clusters=2, components=40)
    with pytest.raises(BtfclError, match="clusters: expected an integer >= 1, got 0"):
        fit_model("lpca", btf, clusters=0)


def test_principal_axes_match_the_svd(rng):
    centred = rng.normal(size=(40, 30)) * np.linspace(3, 0.1, 30)
    centred -= centred.mean(axis=0)
    axes = lpca.principal_axes(centred, 4, rng)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    np.testing.assert_allclose(np.abs(axes.T @ vt[:4].T), np.eye(4), atol=1e-8)
    few = centred[:3] - centred[:3].mean(axis=0)        # spans 2 directions, 4 asked for
    axes = lpca.principal_axes(few, 4, rng)
    np.testing.assert_allclose(axes.T @ axes, np.eye(4), atol=1e-10)


@pytest.mark.parametrize("rows", [3, 40, 90])
def test_the_residual_after_pca_matches_the_svd(rng, monkeypatch, rows):
    # 90 rows: past EXACT_PCA_TEXELS (set to 64), through the principal axes (subspace
    # iteration: a clear gap after 4 axes makes it converge); 3 rows span fewer directions
    # than the 4 components asked for
    monkeypatch.setattr(lpca, "EXACT_PCA_TEXELS", 64)
    scales = np.r_[6.0, 5.0, 4.0, 3.0, np.full(26, 0.3)]
    members = (rng.normal(size=(rows, 30)) * scales + 2.0).astype(np.float32)
    centred = members.astype(np.float64) - members.astype(np.float64).mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    expected = float(np.sum(singular[4:] ** 2))
    # float32 products: within float32 rounding of the rows' total squared size
    assert lpca.pca_residual(members, 4, rng) == pytest.approx(
        expected, abs=1e-5 * float(np.sum(centred ** 2)))


def test_subspace_steps_converge_to_the_leading_axes(rng):
    scales = np.r_[6.0, 4.0, 3.0, np.full(22, 0.5)]     # a clear gap after 3 axes
    members = rng.normal(size=(200, 25)) * scales
    mean = members.mean(axis=0)
    basis = np.linalg.qr(rng.normal(size=(25, 3)))[0]
    for _ in range(60):
        basis = lpca.subspace_step(members, mean, basis)
    _, _, vt = np.linalg.svd(members - mean, full_matrices=False)
    np.testing.assert_allclose(np.abs(basis.T @ vt[:3].T), np.eye(3), atol=1e-6)


def test_seeding_and_kmeans_find_separated_groups(rng):
    centres = rng.normal(size=(5, 12)) * 20
    x = np.concatenate([c + rng.normal(size=(30, 12)) for c in centres])
    seeds = lpca.seed_centres(x, 5, rng)
    assert len(set((seeds // 30).tolist())) == 5          # one seed in each group
    labels = lpca.kmeans(x, x[seeds], 50)
    assert same_partition(labels, np.repeat(np.arange(5), 30))


def test_non_finite_input_stops_the_fit(rng):
    from btfcl.core.metrics import NonFiniteError

    btf, _ = clustered_btf(rng)
    data = btf.to_array()
    data[0, 1, 2, 3, 1] = np.inf
    bad = Btf.from_array(data, btf.views, btf.lights)
    with pytest.raises(NonFiniteError, match=r"texel \(row 2, col 3\), view 0, light 1"):
        fit_model("lpca", bad, clusters=2, components=1)


def test_the_independent_reference_seeds_as_btfcl_does(rng):
    """lpca_reference shares no code with lpca: from equal generators its greedy k-means++
    draws the same seeds, and its k-means from them the same partition."""
    centres = rng.normal(0, 1, (6, 40))
    x = centres[rng.integers(0, 6, 300)] + rng.normal(0, 0.4, (300, 40))
    seed = int(rng.integers(2**31))
    ours = lpca.seed_centres(x, 6, np.random.default_rng(seed))
    theirs = lpca_reference.greedy_seeds(x, 6, np.random.default_rng(seed))
    np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_array_equal(lpca.kmeans(x, x[ours], lpca.KMEANS_ITERATIONS),
                                  lpca_reference.kmeans_labels(x, x[theirs]))
    # and the same initial clusters: the first assignment's error agrees
    x -= x.mean(axis=0)
    means, bases = lpca.initial_clusters(x, 6, 3, np.random.default_rng(seed))
    _, errors, _ = lpca_reference.assign(x, means, bases)
    _, _, history = lpca_reference.fit(x, 6, 3, rng=np.random.default_rng(seed),
                                       restarts=lpca.KMEANS_RESTARTS)
    assert errors.mean() == pytest.approx(history[0], rel=1e-9)
