"""Local PCA (Müller et al. 2003): each texel's apparent BRDF x(v, l, RGB), D = V L 3 values,
belongs to one of K clusters, each a mean plus C orthonormal Eigen-BRDFs:

    BTF(x, v, l) ~ mu_k(v, l) + sum_c w_c(x) b_kc(v, l),   k = cluster(x).

Fitting runs the generalized Lloyd algorithm on a random subset of texels (by default), then
assigns and projects every texel in one more pass over the tiles:

1. seeding: k-means from four greedy k-means++ seedings of the training texels, keeping the
   partition whose per-cluster PCA leaves the least error, and the principal axes of each
   cluster; Lloyd only lowers the error from there, so the result is never worse than the
   best of those k-means runs followed by one PCA per cluster;
2. assignment (OpenCL, ``kernels/lpca.cl`` over products from ``kernels/gemm.cl``): each texel
   goes to the cluster whose mean and subspace reconstruct it with the smallest squared error;
3. update (host, float32 BLAS): per cluster the mean and one warm-started subspace iteration
   with a Rayleigh-Ritz rotation, never forming a D x D covariance;
4. clusters left empty are re-seeded at the worst-reconstructed texels;
5. stop when the mean squared error changes by less than ``tolerance`` (relative), or after
   ``iterations`` rounds.

Textures: ``clusters`` (one uint16 slot: the cluster id per texel), ``weights`` (ceil(C / 4)
RGBA slots: w_{4q..4q+3}), ``means`` (RGB table: entry (k V + v) L + l holds mu_k(v, l)) and
``bases`` (RGB table: entry ((k C + c) V + v) L + l holds b_kc(v, l), c = 0 .. C - 1). In
``snorm8`` the bases are signed normalised 8-bit codes, b_kc's value 1 standing for its
largest magnitude s_kc, and each texel's weights carry its cluster's scales (w_c s_kc, half
floats, as the means), so a renderer reads every precision the same way.
"""

from __future__ import annotations

import math

import numpy as np
import pyopencl as cl
from tqdm import tqdm

from btfcl.compute.device import Device
from btfcl.compute.gemm import Gemm, Operand
from btfcl.core.btf import Tile
from btfcl.core.errors import BtfclError
from btfcl.core.metrics import error_sums
from btfcl.core.precision import (
    SNORM_KINDS,
    as_stored,
    largest_magnitude,
    snorm_codes,
    snorm_values,
    stored,
)
from btfcl.models.decoder import FittedModel, computing_dtype
from btfcl.models.fitter import FitRun, ModelFitter, TilePart, TileWork, Timer
from btfcl.models.spec import LIGHTS, SIZE, VIEWS, GlslSide, ModelSpec, Option, Texture, parameter
from btfcl.output.model import TextureSet
from btfcl.output.textures import SlotLayout, TableLayout

INITIAL_SUBSPACE_ITERATIONS = 8
KMEANS_ITERATIONS = 30        # at most; k-means stops earlier when no texel changes cluster
KMEANS_RESTARTS = 4           # k-means runs from different seedings; the best one is kept
EXACT_PCA_TEXELS = 1024       # initial PCA exactly (n x n eigenproblem) up to this many texels
OPTIONS = (
    Option("clusters", int, 32, "clusters", low=1),
    Option("components", int, 8, "Eigen-BRDFs per cluster", low=1),
    Option("training_texels", int, 8192, "texels the Lloyd iterations train on (0: all)",
           low=0),
    Option("iterations", int, 30, "most Lloyd iterations", low=1),
    Option("tolerance", float, 1e-4,
           "stop when the mean squared error per texel changes by less than this, relative", low=0),
    Option("seed", int, 0, "seed of the training subset and the seeding", low=0),
)


def storage(parameters: dict, shape: tuple[int, ...]) -> dict:
    """Values and bytes per texel by the paper's rule (Table 2): per texel the cluster index
    (1 byte) and C weights (2 bytes each); the clusters' Eigen-BRDFs (2 bytes per value)
    spread over the texels; the cluster means are not counted."""
    views, lights, height, width, _ = shape
    clusters, components = parameters["clusters"], parameters["components"]
    tables = clusters * components * views * lights * 3 / (height * width)
    return {"paper_values_per_texel": 1 + components + tables,
            "paper_bytes_per_texel": 1 + 2 * components + 2 * tables}


def training_count(options: dict, texels: int) -> int:
    """Texels the Lloyd iterations train on: ``training_texels``, 0 or more than there are
    meaning all."""
    wanted = options["training_texels"]
    return texels if wanted <= 0 else min(wanted, texels)


def check(options: dict, shape: tuple[int, ...]) -> None:
    """BtfclError for more components than values per texel, or fewer training texels than
    clusters."""
    views, lights, height, width, _ = shape
    dim, texels = views * lights * 3, height * width
    if options["components"] > dim:
        raise BtfclError(f"LPCA components ({options['components']}) exceed the {dim} values "
                         "per texel")
    training = training_count(options, texels)
    if training < options["clusters"]:
        raise BtfclError(f"{options['clusters']} clusters need at least as many training "
                         f"texels; the material has {texels} and {training} are used for "
                         "training")


def texel_vectors(tile: np.ndarray) -> np.ndarray:
    """Apparent BRDFs of a tile (V, L, h, w, 3) as rows (h w, V L 3), ordered (v, l, RGB)."""
    nv, nl, h, w, _ = tile.shape
    return np.ascontiguousarray(tile.transpose(2, 3, 0, 1, 4).reshape(h * w, nv * nl * 3))


def orthonormal(z: np.ndarray) -> np.ndarray:
    """An orthonormal basis (D, C) of the columns of z (D, C) (reduced QR)."""
    q, _ = np.linalg.qr(z)
    return q


def subspace_step(members: np.ndarray, mean: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """One subspace iteration for the covariance of ``members`` (n, D) started at ``basis``
    (D, C), then Rayleigh-Ritz, so the columns come out ordered by explained variance.
    Computes in the precision of ``members``."""
    dtype = members.dtype
    centred = members - mean.astype(dtype)
    basis = orthonormal(centred.T @ (centred @ basis.astype(dtype)))
    scores = centred @ basis
    _, vectors = np.linalg.eigh(scores.T.astype(np.float64) @ scores)
    return (basis @ vectors[:, ::-1].astype(dtype)).astype(dtype)


def seed_centres(x: np.ndarray, clusters: int, rng: np.random.Generator) -> np.ndarray:
    """Greedy k-means++ seeding: indices of ``clusters`` rows of x (n, D). Each step draws
    2 + log(K) candidates with probability proportional to the squared distance to the
    nearest seed so far and keeps the one that lowers the total the most."""
    norms = np.einsum("nd,nd->n", x, x, dtype=np.float64)

    def distances(rows: np.ndarray) -> np.ndarray:      # (len(rows), n) squared distances
        s = x[rows]
        return np.maximum(norms[None, :] - 2.0 * (s @ x.T).astype(np.float64)
                          + norms[rows][:, None], 0.0)

    trials = 2 + int(np.log(clusters))
    seeds = [int(rng.integers(len(x)))]
    nearest = distances(np.array(seeds))[0]
    for _ in range(1, clusters):
        total = nearest.sum()
        if total <= 0:            # fewer distinct texels than clusters: the rest anywhere
            seeds.append(int(rng.integers(len(x))))
            continue
        candidates = rng.choice(len(x), trials, p=nearest / total)
        updated = np.minimum(nearest[None, :], distances(candidates))
        best = int(updated.sum(axis=1).argmin())
        seeds.append(int(candidates[best]))
        nearest = updated[best]
    return np.array(seeds)


def kmeans(x: np.ndarray, centres: np.ndarray, iterations: int) -> np.ndarray:
    """Lloyd's k-means from ``centres`` (K, D) on rows x (n, D); returns the labels (n,).
    Empty clusters keep their centre."""
    norms = np.einsum("nd,nd->n", x, x, dtype=np.float64)
    centres = centres.copy()
    labels = None
    for _ in range(iterations):
        distance = (norms[:, None] - 2.0 * (x @ centres.T).astype(np.float64)
                    + np.einsum("kd,kd->k", centres, centres, dtype=np.float64)[None, :])
        new = distance.argmin(axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        membership = np.zeros((len(centres), len(x)), dtype=x.dtype)
        membership[labels, np.arange(len(x))] = 1
        counts = membership.sum(axis=1)
        filled = counts > 0
        centres[filled] = (membership[filled] @ x) / counts[filled, None]
    return labels


def principal_axes(centred: np.ndarray, components: int,
                   rng: np.random.Generator) -> np.ndarray:
    """The ``components`` leading principal axes (D, C), float64, of centred rows (n, D),
    completed with random orthonormal directions when the rows span fewer."""
    d = centred.shape[1]
    if len(centred) <= EXACT_PCA_TEXELS:      # through the small n x n Gram matrix
        values, vectors = np.linalg.eigh(centred @ centred.T)
        keep = np.argsort(values)[::-1][:components]
        keep = keep[values[keep] > 1e-12 * max(values.max(), 1e-300)]
        axes = centred.T @ vectors[:, keep] / np.sqrt(values[keep])
        if axes.shape[1]:   # re-orthonormalised: small singular values lose orthogonality
            axes = orthonormal(axes)
    else:                                     # large groups: subspace iteration
        axes = orthonormal(rng.normal(size=(d, components)))
        for _ in range(INITIAL_SUBSPACE_ITERATIONS):
            axes = orthonormal(centred.T @ (centred @ axes))
    if axes.shape[1] < components:
        extra = rng.normal(size=(d, components - axes.shape[1]))
        axes = orthonormal(np.concatenate([axes, extra - axes @ (axes.T @ extra)], axis=1))
    return axes


def pca_residual(members: np.ndarray, components: int, rng: np.random.Generator) -> float:
    """The squared error left in rows ``members`` (n, D) by their mean and ``components``
    leading principal axes: up to EXACT_PCA_TEXELS rows, the trace of the centred rows' n x n
    Gram matrix less its largest eigenvalues (float32 products, float64 eigenvalues; no
    axes formed); beyond, through :func:`principal_axes` in float64."""
    if len(members) <= EXACT_PCA_TEXELS:
        centred = members - members.mean(axis=0, dtype=np.float64).astype(members.dtype)
        gram = (centred @ centred.T).astype(np.float64)
        return float(np.trace(gram) - np.linalg.eigvalsh(gram)[::-1][:components].sum())
    rows = members.astype(np.float64)
    centred = rows - rows.mean(axis=0)
    captured = centred @ principal_axes(centred, components, rng)
    return float(np.sum(centred * centred) - np.sum(captured * captured))


def _groups(x: np.ndarray, labels: np.ndarray):
    """(cluster, mean (D,), centred members (n, D)) in float64 for each non-empty group."""
    for k in np.unique(labels):
        members = x[labels == k].astype(np.float64)
        mean = members.mean(axis=0)
        yield k, mean, members - mean


def initial_clusters(x: np.ndarray, clusters: int, components: int,
                     rng: np.random.Generator,
                     restarts: int = KMEANS_RESTARTS) -> tuple[np.ndarray, np.ndarray]:
    """Means (K, D) and bases (K, D, C) to start Lloyd from: k-means from ``restarts`` greedy
    k-means++ seedings, keeping the partition whose per-cluster PCA leaves the least error,
    then each group's principal axes. Lloyd only lowers the error from there, so the fit is
    never worse than the best of those k-means runs followed by one PCA per cluster (exactly
    so for groups of up to EXACT_PCA_TEXELS texels)."""
    best, best_residual = None, np.inf
    for _ in range(restarts):
        labels = kmeans(x, x[seed_centres(x, clusters, rng)], KMEANS_ITERATIONS)
        residual = sum(pca_residual(x[labels == k], components, rng)
                       for k in np.unique(labels))
        if residual < best_residual:
            best, best_residual = labels, residual
    # clusters k-means left empty restart at random texels; Lloyd re-seeds them if needed
    means = x[rng.integers(len(x), size=clusters)].copy()
    bases = np.stack([orthonormal(rng.normal(size=(x.shape[1], components)))
                      for _ in range(clusters)]).astype(x.dtype)
    for k, mean, centred in _groups(x, best):
        means[k] = mean
        bases[k] = principal_axes(centred, components, rng)
    return means, bases


class Assigner:
    """Cluster assignment and projection on OpenCL for fixed means and bases."""

    def __init__(self, gemm: Gemm, means: np.ndarray, bases: np.ndarray):
        self.gemm = gemm
        k, d, c = bases.shape
        self.clusters, self.components = k, c
        rows = np.concatenate([bases.transpose(0, 2, 1).reshape(k * c, d), means])
        self.rows = gemm.upload(rows.astype(np.float32))
        self.mu2 = np.einsum("kd,kd->k", means, means, dtype=np.float64).astype(np.float32)
        self.mu_b = np.einsum("kd,kdc->kc", means, bases, dtype=np.float64).astype(np.float32)
        program = gemm.device.program("lpca", {"VW": gemm.vw, "CLUSTERS": k,
                                                "COMPONENTS": c})
        self._squares = cl.Kernel(program, "row_squares")
        self._assign = cl.Kernel(program, "lpca_assign")

    def __call__(self, x: np.ndarray | Operand) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cluster (n,), squared error (n,) and coefficients (n, C) of rows x (n, D)."""
        device, mf = self.gemm.device, cl.mem_flags
        x = x if isinstance(x, Operand) else self.gemm.upload(x)
        n = x.shape[1]
        proj = self.gemm.nt(x, self.rows)[0].astype(np.float32)
        squares = cl.Buffer(device.context, mf.READ_WRITE, size=4 * n)
        device.launch(self._squares, (n,), x.buffer, np.int32(n), np.int32(x.padded_k),
                      squares, scalar=True)

        def upload(a):
            return cl.Buffer(device.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                             hostbuf=np.ascontiguousarray(a, dtype=np.float32))

        cluster = np.empty(n, np.int32)
        error = np.empty(n, np.float32)
        coefficients = np.empty((n, self.components), np.float32)
        outputs = [cl.Buffer(device.context, mf.WRITE_ONLY, size=a.nbytes)
                   for a in (cluster, error, coefficients)]
        device.launch(self._assign, (n,), np.int32(n), upload(proj), squares,
                      upload(self.mu2), upload(self.mu_b), *outputs, scalar=True)
        for array, buffer in zip((cluster, error, coefficients), outputs, strict=True):
            cl.enqueue_copy(device.queue, array, buffer)
        return cluster, error, coefficients


def reconstruct(cluster: np.ndarray, coefficients: np.ndarray, means: np.ndarray,
                bases: np.ndarray) -> np.ndarray:
    """Texels (n, D) from their clusters (n,), coefficients (n, C), the clusters' means
    (K, D) and bases (K, D, C); one matrix product per cluster."""
    out = np.empty((len(cluster), means.shape[1]), dtype=np.float32)
    for k in np.unique(cluster):
        members = cluster == k
        out[members] = means[k] + coefficients[members] @ bases[k].T
    return out


def update(x: np.ndarray, assignment: np.ndarray, errors: np.ndarray, means: np.ndarray,
           bases: np.ndarray) -> int:
    """Lloyd's update in place: each cluster's mean and subspace from its texels; empty
    clusters re-seeded at the worst-fit texels. Returns the number re-seeded."""
    counts = np.bincount(assignment, minlength=len(means))
    worst = iter(np.argsort(-errors, kind="stable"))
    reseeded = 0
    for k in range(len(means)):
        if counts[k] == 0:
            t = next(worst)
            means[k] = x[t]
            bases[k] = bases[assignment[t]]
            reseeded += 1
            continue
        members = x[assignment == k]
        means[k] = members.mean(axis=0, dtype=np.float64)
        bases[k] = subspace_step(members, means[k], bases[k])
    return reseeded


class TrainingWork(TileWork):
    """The apparent BRDFs (n, D) of the training texels a tile holds, with their positions
    in the training set (n,); the texels are (rows, cols) ``positions`` of the material."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray):
        self.rows, self.cols = rows, cols

    def __call__(self, tile: Tile, device: Device, timer: Timer) -> tuple:
        rows, cols = tile.rows, tile.cols
        r, c = self.rows, self.cols
        inside = np.flatnonzero((r >= rows.start) & (r < rows.stop)
                                & (c >= cols.start) & (c < cols.stop))
        local = (r[inside] - rows.start) * (cols.stop - cols.start) + c[inside] - cols.start
        return inside, texel_vectors(tile.data)[local]


def value_precision(kind: str) -> str:
    """The precision of the means and weights in an output of precision kind ``kind``: its
    own, half floats for snorm8 (whose codes hold the bases only)."""
    return "half" if kind == "snorm8" else kind


def basis_scales(bases: np.ndarray) -> np.ndarray:
    """Per cluster and component the value 1 of an 8-bit Eigen-BRDF (K, C): its largest
    magnitude over the (v, l, RGB) entries of ``bases`` (K, D, C) (1 where that is 0)."""
    largest = np.abs(bases).max(axis=1).astype(np.float64)
    return np.where(largest > 0, largest, 1.0)


def stored_bases(bases: np.ndarray, kind: str) -> np.ndarray:
    """The bases (K, D, C) as a decoder reads them from the ``bases`` table of precision
    kind ``kind`` (snorm8: in units of :func:`basis_scales`), float64."""
    if kind != "snorm8":
        return as_stored(bases, kind)
    return snorm_values(snorm_codes(bases, basis_scales(bases)[:, None, :]))


def stored_weights(coefficients: np.ndarray, cluster: np.ndarray, bases: np.ndarray,
                   kind: str) -> np.ndarray:
    """Texels' weights (n, C), of clusters ``cluster`` (n,), as the ``weights`` texture of
    precision kind ``kind`` stores them (snorm8: times their cluster's basis scales),
    float64."""
    if kind == "snorm8":
        coefficients = coefficients * basis_scales(bases)[cluster]
    return as_stored(coefficients, value_precision(kind))


class AssignmentWork(TileWork):
    """A tile's cluster ids (h, w) and weights (h w, C) for fixed clusters (``means``
    relative to ``centre``, ``bases``), and its errors with the model as each precision
    stores it."""

    def __init__(self, centre: np.ndarray, means: np.ndarray, bases: np.ndarray):
        self.centre, self.means, self.bases = centre, means, bases

    def build(self, device: Device) -> tuple:
        """The assigner, and the clusters as each precision stores them (absolute means,
        bases in units of their scales)."""
        absolute = self.means + self.centre
        stored = {kind: (as_stored(absolute, value_precision(kind), np.float32),
                         stored_bases(self.bases, kind).astype(np.float32))
                  for kind in SNORM_KINDS}
        return Assigner(Gemm(device), self.means, self.bases), stored

    def __call__(self, tile: Tile, device: Device, timer: Timer) -> TilePart:
        nv, nl, h, w, _ = tile.data.shape
        data = texel_vectors(tile.data)
        assign, stored = self.built(device)
        with timer.phase("projection"):
            cluster, _, coefficients = assign(data - self.centre)
        errors = {}
        with timer.phase("error"):
            for kind, (means, bases) in stored.items():
                weights = stored_weights(coefficients, cluster, self.bases, kind)
                difference = reconstruct(cluster, weights.astype(np.float32), means, bases)
                difference -= data
                eps, squared = error_sums(difference.reshape(h * w, nv * nl, 3), 1)
                errors[kind] = (eps.reshape(h, w), squared)
        return TilePart(errors, (cluster.reshape(h, w), coefficients))


class LpcaFitter(ModelFitter):
    """Local PCA for the fit driver: the training set and the Lloyd iterations in
    :meth:`prepare` (the iterations on this process's device), then each tile's
    assignment, projection and errors."""

    main_pass = "LPCA projection"
    mip_rule = "projected"
    kinds = SNORM_KINDS
    half_ranged = ("snorm8", "half")      # snorm8 keeps the means and weights in half

    def __init__(self, run: FitRun, options: dict):
        super().__init__(run, options)
        self.clusters_of: LpcaFitter | None = None
        _, _, height, width, _ = run.btf.shape
        self.training = training_count(options, height * width)
        self.clusters, self.components = options["clusters"], options["components"]
        self.layouts = {"clusters": SlotLayout.plan(1, height, width, 1),
                        "weights": SlotLayout.plan(math.ceil(self.components / 4), height,
                                                   width, 4)}
        # cluster ids in 16 bits where they fit
        self.id_precision = "uint16" if self.clusters <= 2**16 else "uint"
        self.ids = self.layouts["clusters"].allocate(self.id_precision)
        self.weights = self.layouts["weights"].allocate("float")

    def _training_set(self, rng: np.random.Generator) -> np.ndarray:
        """The training texels' apparent BRDFs (n, D), a random subset of the tiles."""
        btf = self.run.btf
        nv, nl, _, width, _ = btf.shape
        chosen = np.sort(rng.choice(btf.height * width, self.training, replace=False))
        x = np.empty((self.training, nv * nl * 3), dtype=np.float32)
        work = TrainingWork(*np.divmod(chosen, width))
        for _, _, (inside, rows) in self.run.map_tiles(work, "LPCA training set"):
            x[inside] = rows
        return x

    def level_fitter(self, run: FitRun) -> LpcaFitter:
        """A mip level's fitter: it assigns and projects the level's texels on this fit's
        clusters, which the bases table holds for every level."""
        level = LpcaFitter(run, self.options)
        level.clusters_of = self
        return level

    def prepare(self) -> None:
        if self.clusters_of is not None:
            fitted = self.clusters_of
            self.work, self.means, self.bases = fitted.work, fitted.means, fitted.bases
            self.history, self.reseeds, self.status = [], 0, "projected"
            return
        rng = np.random.default_rng(self.options["seed"])
        timer = self.run.timer
        x = self._training_set(rng)
        with timer.phase("seeding"):
            centre = x.mean(axis=0, dtype=np.float64).astype(np.float32)
            x -= centre
            means, bases = initial_clusters(x, self.clusters, self.components, rng)
        self.history, self.reseeds, self.status = [], 0, "iteration cap"
        gemm = Gemm(self.run.device)
        training_rows = gemm.upload(x)
        bar = tqdm(range(self.options["iterations"]), desc="LPCA Lloyd", unit="it",
                   disable=not self.run.progress, leave=False)
        for _ in bar:
            with timer.phase("assignment"):
                assignment, errors, _ = Assigner(gemm, means, bases)(training_rows)
            objective = float(errors.mean(dtype=np.float64))
            self.history.append(objective)
            bar.set_postfix(mse=f"{objective:.5g}")
            self.run.log(f"LPCA iteration {len(self.history)}: squared error per texel "
                         f"{objective:.6g} (the mean over the training texels of the sum over "
                         f"each one's {x.shape[1]} values)")
            if (len(self.history) > 1 and abs(self.history[-2] - objective)
                    <= self.options["tolerance"] * self.history[-2]):
                self.status = "converged"
                break
            with timer.phase("update"):
                self.reseeds += update(x, assignment, errors, means, bases)
        self.work = AssignmentWork(centre, means, bases)
        self.means, self.bases = means + centre, bases

    def tile_work(self) -> AssignmentWork:
        return self.work

    def keep(self, rows: slice, cols: slice, values: tuple) -> None:
        cluster, coefficients = values
        h, w = cluster.shape
        self.layouts["clusters"].put(self.ids, 0, rows, cols, cluster.reshape(h, w, 1))
        padded = np.zeros((h * w, self.layouts["weights"].count * 4), np.float32)
        padded[:, :self.components] = coefficients
        for q in range(self.layouts["weights"].count):
            self.layouts["weights"].put(self.weights, q, rows, cols,
                                        padded[:, 4 * q:4 * q + 4].reshape(h, w, 4))

    def largest(self) -> float:
        return largest_magnitude(self.means, self.bases, *self.weights)

    def textures(self, precision: str) -> dict[str, TextureSet]:
        nv, nl = self.run.btf.shape[:2]
        values = value_precision(precision)
        means = TableLayout.plan(self.clusters * nv * nl, 3)
        table = TableLayout.plan(self.clusters * self.components * nv * nl, 3)
        bases = self.bases.transpose(0, 2, 1)                                 # (K, C, D)
        if precision == "snorm8":
            bases = snorm_codes(bases, basis_scales(self.bases)[:, :, None])
        return {
            "clusters": TextureSet(self.layouts["clusters"], self.id_precision, self.ids,
                                   "cluster id of each texel"),
            "weights": TextureSet(self.layouts["weights"], values,
                                  self._stored_weights(precision),
                                  "slot q: weights w_{4q..4q+3} of each texel" +
                                  (" times the bases' scales" if precision == "snorm8" else "")),
            "means": TextureSet(means, values, [means.pack(stored(self.means, values)
                                                           .reshape(-1, 3), values)],
                                "entry (k*V+v)*L+l: mu_k(v,l)"),
            "bases": TextureSet(table, precision,
                                [table.pack(stored(bases, precision).reshape(-1, 3), precision)],
                                "entry ((k*C+c)*V+v)*L+l: b_kc(v,l)" +
                                (" in units of its largest magnitude" if precision == "snorm8"
                                 else "")),
        }

    def _stored_weights(self, precision: str) -> list[np.ndarray]:
        """The weight slots as the ``weights`` texture of ``precision`` stores them
        (:func:`stored_weights`)."""
        height, width = self.run.btf.height, self.run.btf.width
        everywhere = slice(0, height), slice(0, width)
        ids = self.layouts["clusters"].get(self.ids, 0, *everywhere)[..., 0].astype(np.int64)
        layout = self.layouts["weights"]
        slots = np.concatenate([layout.get(self.weights, q, *everywhere)
                                for q in range(layout.count)], axis=-1)    # (H, W, 4 Q)
        slots[..., :self.components] = stored_weights(
            slots[..., :self.components].reshape(-1, self.components), ids.ravel(),
            self.bases, precision).reshape(height, width, self.components)
        arrays = layout.allocate(value_precision(precision))
        for q in range(layout.count):
            layout.put(arrays, q, *everywhere, slots[..., 4 * q:4 * q + 4])
        return arrays

    def parameters(self) -> dict:
        return {**self.options, "training_texels": self.training}

    def summary(self, precision: str) -> dict:
        height, width = self.run.btf.height, self.run.btf.width
        ids = self.layouts["clusters"].get(self.ids, 0, slice(0, height), slice(0, width))
        return {"status": self.status, "iterations_run": len(self.history),
                "objective": self.history, "reseeded_clusters": self.reseeds,
                "cluster_sizes": np.bincount(ids.ravel(), minlength=self.clusters).tolist()}

    def note(self, precision: str) -> str:
        return f", {len(self.history)} iterations, {self.status}"


class LpcaModel(FittedModel):
    """Reference decoder of a local-PCA output."""

    def __init__(self, *args):
        super().__init__(*args)
        self.clusters = int(self.parameters["clusters"])
        self.components = int(self.parameters["components"])
        nv, nl = len(self.views), len(self.lights)
        means, bases = self.textures["means"], self.textures["bases"]
        codes = bases.layout.unpack(bases.arrays[0])
        values = snorm_values(codes) if bases.precision == "snorm8" else codes
        self._bases = np.concatenate([
            means.layout.unpack(means.arrays[0]).reshape(self.clusters, 1, nv, nl, 3),
            values.reshape(self.clusters, self.components, nv, nl, 3)], axis=1
        ).astype(np.float64)                                   # (K, C + 1, V, L, 3)
        self._bases_of = {np.float64: self._bases}             # ... in each dtype used
        self._ids = self.textures["clusters"]
        self._weights = self.textures["weights"]

    def decode(self, rows: slice, cols: slice, views: np.ndarray, lights: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
        ids = self._ids.layout.get(self._ids.arrays, 0, rows, cols)[..., 0].astype(np.int64)
        slots = self._weights.layout
        w = np.concatenate([slots.get(self._weights.arrays, q, rows, cols)
                            for q in range(slots.count)], axis=-1)[..., :self.components]
        out = np.empty((len(views), *ids.shape, 3)) if out is None else out
        dtype = computing_dtype(out)
        bases = self._bases_of.get(dtype)
        if bases is None:          # two threads asking at once make the same copy
            bases = self._bases_of.setdefault(dtype, self._bases.astype(dtype))
        nv, nl = bases.shape[2:4]
        # every measured pair in order (``measured``): the tables as they are, not gathered
        every = len(views) == nv * nl and np.array_equal(views * nl + lights,
                                                         np.arange(nv * nl))
        for k in np.unique(ids):                               # one cluster at a time
            texels = ids == k
            table = (bases[k].reshape(self.components + 1, nv * nl, 3) if every
                     else bases[k][:, views, lights])          # (C+1, P, 3)
            values = w[texels].astype(dtype) @ table[1:].reshape(self.components, -1)
            out[:, texels] = table[0][:, None] + values.reshape(-1, *table.shape[1:]
                                                                ).transpose(1, 0, 2)
        return out


def label(options: dict) -> str:
    return f"lpca {options['clusters']}x{options['components']}"


SPEC = ModelSpec(
    name="lpca", title="local PCA", fitter=LpcaFitter, decoder=LpcaModel, options=OPTIONS,
    storage=storage, label=label, check=check,
    glsl=GlslSide(function="btf_lpca",
                  snippets=("btf_texture.glsl", "btf_directions.glsl", "btf_lpca.glsl"),
                  textures=(Texture("clusters", "usampler2D"), Texture("weights"),
                            Texture("means"), Texture("bases")),
                  directions=("views", "lights"),
                  scalars=(SIZE, parameter("components", "components"), VIEWS, LIGHTS)),
    trials=({"clusters": 8, "components": 4}, {"clusters": 16, "components": 4},
            {"clusters": 32, "components": 8}), trial_texels=4096)
