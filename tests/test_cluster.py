"""Fits over a Dask LocalCluster: exactly the output of one process for every model (PCA's
Gram matrices are summed in grid order whatever order the tiles finish in), from the
command line too, and clear errors for a scheduler that cannot be reached or a missing
Dask."""

import importlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import dask
import numpy as np
import pytest
from click.testing import CliRunner

from btfcl.cli import main
from btfcl.cluster import connect as connect_module
from btfcl.cluster.checkpoint import SUFFIX, WRITER, checkpoint_folder
from btfcl.cluster.connect import ClusterError, connect
from btfcl.cluster.fit import fit_on_cluster
from btfcl.cluster.tiles import ClusterTiles, guided_runs
from btfcl.core.btf import Btf
from btfcl.core.errors import BtfclError
from btfcl.io import open_btf, save_btf
from btfcl.models import fit_model
from btfcl.output.model import read_manifest, read_textures
from btfcl.synth.render import synthesize

TILE = (3, 8)          # 3 tiles a pass on an 8 x 8 material, so workers share every pass
SMALL = {"laf": {"lobes": 2, "starts": 2, "iterations": 15},
         "slaf": {"lobes": 1, "starts": 1, "iterations": 10},
         "rf": {"lobes": 1, "starts": 1, "iterations": 10},
         "pca": {"components": 4},
         "lpca": {"clusters": 3, "components": 2, "training_texels": 0, "iterations": 5}}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("cluster") / "stone.zarr"
    save_btf(synthesize("stone", 8, seed=3), path)
    return path


@pytest.fixture(scope="module")
def client():
    with connect("local:2") as client:
        yield client


def textures(output) -> dict[str, list[np.ndarray]]:
    return {name: texture.arrays for name, texture in output.textures.items()}


@pytest.mark.parametrize("model", list(SMALL))
def test_a_cluster_fit_equals_the_single_process_fit(store, client, model):
    btf = open_btf(store)
    alone = fit_model(model, btf, tile_shape=TILE, **SMALL[model])
    spread = fit_model(model, btf, tile_shape=TILE, executor=ClusterTiles(client, str(store)),
                       **SMALL[model])
    assert alone.manifest["parameters"] == spread.manifest["parameters"]
    for name, arrays in textures(alone).items():
        for a, b in zip(arrays, textures(spread)[name], strict=True):
            np.testing.assert_array_equal(b, a)
    for key in ("eps_avg", "eps_min", "eps_max", "rmse"):
        assert spread.manifest["fit"][key] == alone.manifest["fit"][key]
    for name, values in alone.maps.items():
        np.testing.assert_array_equal(spread.maps[name], values)


def test_the_command_line_writes_the_same_output(store, tmp_path):
    runner = CliRunner()
    alone = runner.invoke(main, ["-q", "fit", str(store), "--model", "laf", "--lobes", "1",
                                 "--tile", "3x8", "-o", str(tmp_path / "alone")])
    assert alone.exit_code == 0, alone.output
    spread = runner.invoke(main, ["-q", "fit", str(store), "--model", "laf", "--lobes", "1",
                                  "--tile", "3x8", "-o", str(tmp_path / "spread"),
                                  "--cluster", "local:2", "--json"])
    assert spread.exit_code == 0, spread.output
    assert json.loads(spread.output)["model"] == "laf"
    first, second = (read_manifest(tmp_path / name) for name in ("alone", "spread"))
    for name, texture in read_textures(tmp_path / "alone", first).items():
        for a, b in zip(texture.arrays, read_textures(tmp_path / "spread", second)[name].arrays,
                        strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_source_that_is_not_a_store_is_converted_for_the_workers(store, tmp_path):
    save_btf(open_btf(store), tmp_path / "stone.npz")
    result = CliRunner().invoke(main, ["-q", "fit", str(tmp_path / "stone.npz"), "--model",
                                       "pca", "--components", "2", "-o", str(tmp_path / "out"),
                                       "--cluster", "local:1"])
    assert result.exit_code == 0, result.output
    manifest = read_manifest(tmp_path / "out")
    assert manifest["model"] == "pca"
    assert manifest["provenance"]["path"] == str(tmp_path / "stone.npz")   # not its copy
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "stone.npz"]


def test_nan_samples_a_worker_meets_are_named_and_leave_nothing_behind(store, tmp_path):
    data = open_btf(store).to_array()
    data[2, 5, 1, 6, 0] = np.nan
    save_btf(Btf.from_array(data, open_btf(store).views, open_btf(store).lights),
             tmp_path / "holes.npz")
    result = CliRunner().invoke(main, ["-q", "fit", str(tmp_path / "holes.npz"), "--model",
                                       "laf", "-o", str(tmp_path / "out"), "--cluster",
                                       "local:1"])
    assert result.exit_code == 1
    assert re.search(r"worker tcp://\S+: the input has 1 NaN or infinite values in texels "
                     r"rows 0..7, cols 0..7; the first at texel \(row 1, col 6\), view 2, "
                     r"light 5", result.output), result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["holes.npz"]     # no checkpoint


def test_results_come_straight_from_workers_the_client_reaches(client, monkeypatch):
    assert client.direct_to_workers is True
    with dask.config.set({"distributed.client.direct-to-workers": False}):
        with connect("local:1") as told:
            assert told.direct_to_workers is False
    lines = []

    async def unreachable(address, connection_args):
        return False

    monkeypatch.setattr(connect_module, "_reaches", unreachable)
    with connect("local:1", log=lines.append) as through_scheduler:
        assert through_scheduler.direct_to_workers is False
        assert through_scheduler.submit(sum, [1, 2]).result() == 3
    assert any("cannot be reached from here" in line for line in lines)


def test_a_worker_address_nothing_listens_on_is_not_reached(client):
    assert client.sync(connect_module._reaches, "tcp://127.0.0.1:9", {}) is False


def test_an_unreachable_scheduler_is_reported_in_bounded_time():
    with pytest.raises(ClusterError, match=r"cannot reach the Dask scheduler at "
                                           r"tcp://127\.0\.0\.1:9 within 2 s"):
        with connect("tcp://127.0.0.1:9", timeout=2):
            pass


@pytest.mark.parametrize(("address", "message"), [
    ("local:abc", "local:N takes a whole number of workers N, not 'abc'"),
    ("local:-2", "local:N takes a whole number of workers N, not '-2'"),
    ("local:0", "a local cluster needs at least 1 worker"),
    ("tcp://127.0.0.1:abc", "not a scheduler address such as tcp://HOST:PORT")])
def test_malformed_addresses_are_refused_at_once(address, message):
    with pytest.raises(ClusterError, match=re.escape(f"--cluster {address}: {message}")):
        with connect(address, timeout=2):
            pass


def test_without_dask_the_cluster_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    monkeypatch.delitem(sys.modules, "btfcl.cluster.connect")
    with pytest.raises(BtfclError, match=r"pip install 'btfcl\[cluster\]'"):
        importlib.import_module("btfcl.cluster.connect")


class Stop(Exception):
    """Stands for Ctrl-C in the middle of a fit."""


@pytest.mark.parametrize("damaged", [False, True])
def test_a_stopped_fit_resumes_from_its_checkpoint(store, client, tmp_path, monkeypatch,
                                                   damaged):
    btf, output = open_btf(store), tmp_path / "laf"
    original = ClusterTiles.map

    def stopping(self, run, work, description, grid):
        for index, item in enumerate(original(self, run, work, description, grid)):
            if index == 2:
                raise Stop                       # after two tiles were kept
            yield item

    monkeypatch.setattr(ClusterTiles, "map", stopping)
    with pytest.raises(Stop):
        fit_on_cluster("laf", btf, store, output, client, tile_shape=(2, 8), **SMALL["laf"])
    # the checkpoint's writer is not waited for when a fit ends in an exception (a signal
    # may leave its locks held); it still writes the tiles handed to it, in the background
    for thread in threading.enumerate():
        if thread.name == WRITER:
            thread.join(timeout=60)
    assert not output.exists()
    kept = sorted(checkpoint_folder(output).rglob(f"*{SUFFIX}"))
    assert len(kept) == 2
    if damaged:                                  # a damaged kept tile is fitted again
        kept[0].write_bytes(kept[0].read_bytes()[:100])
    monkeypatch.setattr(ClusterTiles, "map", original)
    result, counts = fit_on_cluster("laf", btf, store, output, client, tile_shape=(2, 8),
                                    **SMALL["laf"])
    assert counts == ({"restored": 1, "computed": 3} if damaged else
                      {"restored": 2, "computed": 2})
    assert not checkpoint_folder(output).exists()
    alone = fit_model("laf", btf, tile_shape=(2, 8), **SMALL["laf"])
    for name, arrays in textures(alone).items():
        for a, b in zip(arrays, textures(result)[name], strict=True):
            np.testing.assert_array_equal(b, a)


def test_a_killed_worker_loses_only_its_running_tiles(store, tmp_path, monkeypatch):
    btf = open_btf(store)
    original = ClusterTiles.map
    killed = []

    def killing(self, run, work, description, grid):
        for index, item in enumerate(original(self, run, work, description, grid)):
            if index == 1:                       # some tiles done, the rest still to come
                pids = self.client.run(os.getpid)
                address = sorted(pids)[0]
                os.kill(pids[address], signal.SIGKILL)
                killed.append((address, len(grid) - index - 1))
            yield item

    with connect("local:2") as client:
        monkeypatch.setattr(ClusterTiles, "map", killing)
        result, _ = fit_on_cluster("laf", btf, store, tmp_path / "laf", client,
                                   tile_shape=(1, 8), **SMALL["laf"])
    assert killed and killed[0][1] > 0
    alone = fit_model("laf", btf, tile_shape=(1, 8), **SMALL["laf"])
    for name, arrays in textures(alone).items():
        for a, b in zip(arrays, textures(result)[name], strict=True):
            np.testing.assert_array_equal(b, a)
    assert result.manifest["fit"]["lm"] == alone.manifest["fit"]["lm"]


JOBS = """\
[[jobs]]
source = "{store}"
model = "laf"
options = {{ lobes = 1, starts = 1, iterations = 5 }}

[[jobs]]
name = "too-many"
source = "{store}"
model = "pca"
options = {{ components = 99 }}

[[jobs]]
source = "{store}"
model = "pca"
options = {{ components = 2 }}

[[jobs]]
name = "missing"
source = "missing.zarr"
model = "laf"
"""


@pytest.mark.parametrize("cluster", [[], ["--cluster", "local:2"]], ids=["alone", "cluster"])
def test_a_batch_reports_a_failing_job_and_fits_the_others(store, tmp_path, cluster):
    jobs = tmp_path / "jobs.toml"
    jobs.write_text(JOBS.format(store=store))
    result = CliRunner().invoke(main, ["-q", "batch", str(jobs), "-o", str(tmp_path / "out"),
                                       "--json", *cluster])
    assert result.exit_code == 1, result.output
    rows = {row["name"]: row for row in json.loads(result.output)}
    assert [rows[n]["status"] for n in ("stone-laf", "too-many", "stone-pca", "missing")] == [
        "fitted", "failed", "fitted", "failed"]
    assert "99 PCA components, but the data has 81 measured lights" in rows["too-many"]["error"]
    missing = tmp_path.resolve() / "missing.zarr"
    assert rows["missing"]["error"] == f"{missing}: no such file or folder"
    assert read_manifest(tmp_path / "out" / "stone-pca")["parameters"] == {"components": 2}
    assert not (tmp_path / "out" / "too-many").exists()


def test_jobs_files_name_the_line_of_what_is_wrong(store, tmp_path):
    from btfcl.scene.batch import read_jobs
    from btfcl.scene.manifest import SceneError

    jobs = tmp_path / "jobs.toml"
    jobs.write_text(JOBS.format(store=store).replace("lobes = 1", "lobes = 7"))
    with pytest.raises(SceneError, match=r"jobs\.toml:4: jobs\[0\]\.options: lobes: expected "
                                         r"an integer from 1 to 4, got 7"):
        read_jobs(jobs, tmp_path / "out")


def test_a_scene_build_on_the_cluster_equals_the_local_build(client, tmp_path):
    from btfcl.scene.build import SceneBuild
    from tests.test_scene_build import write_scene

    scene = write_scene(tmp_path)
    local = SceneBuild(scene, tmp_path / "local", log=lambda line: None).run()
    spread = SceneBuild(scene, tmp_path / "spread", log=lambda line: None,
                        cluster=client).run()
    assert spread["materials"].keys() == local["materials"].keys()
    for name, entry in local["materials"].items():
        assert spread["materials"][name]["model"] == entry["model"]
        first = read_manifest(tmp_path / "local" / entry["path"])
        second = read_manifest(tmp_path / "spread" / entry["path"])
        assert set(first["textures"]) == set(second["textures"])
        a = read_textures(tmp_path / "local" / entry["path"], first)
        b = read_textures(tmp_path / "spread" / entry["path"], second)
        for texture in a:
            for x, y in zip(a[texture].arrays, b[texture].arrays, strict=True):
                np.testing.assert_array_equal(x, y)


def test_a_worker_without_a_usable_device_is_named():
    with pytest.raises(BtfclError, match=r"worker tcp://\S+: no OpenCL device matches "
                                         r"'no-such-device'"):
        with connect("local:1", device="no-such-device"):
            pass


def test_tasks_shrink_to_single_tiles_as_a_pass_goes_on():
    runs = guided_runs(list(range(24)), workers=2)
    assert [len(run) for run in runs] == [6, 5, 4, 3, 2, 1, 1, 1, 1]
    assert [tile for run in runs for tile in run] == list(range(24))
    assert guided_runs(list(range(3)), workers=8) == [[0], [1], [2]]
    capped = guided_runs(list(range(24)), workers=1, longest=4)
    assert [len(run) for run in capped] == [4, 4, 4, 4, 4, 2, 1, 1]


def _page_faults_of_buffers(count: int = 200) -> int:
    """Minor page faults of ``count`` 1 MiB buffers, each filled and freed in turn."""
    import resource
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(count):
        np.ones(2**18, np.float32)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


@pytest.mark.skipif(not sys.platform.startswith("linux") or os.confstr("CS_GNU_LIBC_VERSION")
                    is None, reason="the allocator thresholds are glibc's")
def test_workers_reuse_freed_buffers_as_one_process_does(client):
    # 200 fresh 1 MiB buffers would fault in 200 x 256 pages; reused ones almost none
    faults = client.run(_page_faults_of_buffers)
    assert all(count < 200 * 256 // 10 for count in faults.values()), faults


def test_a_store_a_worker_cannot_read_is_named(store, client, tmp_path):
    with pytest.raises(BtfclError, match=r"worker tcp://\S+: .*missing\.zarr"):
        fit_model("pca", open_btf(store), components=2,
                  executor=ClusterTiles(client, str(tmp_path / "missing.zarr")))


def test_workers_read_a_store_at_a_url(store, tmp_path):
    url = store.resolve().as_uri()                       # file:///..., read through fsspec
    result = CliRunner().invoke(main, ["-q", "fit", url, "--model", "laf", "--lobes", "1",
                                       "--tile", "3x8", "-o", str(tmp_path / "out"),
                                       "--cluster", "local:1"])
    assert result.exit_code == 0, result.output
    expected = fit_model("laf", open_btf(store), lobes=1, tile_shape=TILE)
    fitted = read_manifest(tmp_path / "out")
    for name, texture in read_textures(tmp_path / "out", fitted).items():
        for a, b in zip(texture.arrays, expected.textures[name].arrays, strict=True):
            np.testing.assert_array_equal(a, b.astype(a.dtype))


def test_an_image_set_is_converted_on_the_workers_a_view_per_task(store, client, tmp_path):
    from btfcl.cluster.convert import convert_on_cluster

    save_btf(open_btf(store), tmp_path / "images")              # an EXR folder
    convert_on_cluster(tmp_path / "images", tmp_path / "converted.zarr", client)
    np.testing.assert_array_equal(open_btf(tmp_path / "converted.zarr").to_array(),
                                  open_btf(tmp_path / "images").to_array())


def test_a_bonn_file_is_converted_on_the_workers_by_tiles(client, tmp_path, rng, monkeypatch):
    from btfcl.cluster import convert as convert_module
    from tests.ubo_btf_writer import dfmf_body, write_btf

    monkeypatch.setattr(convert_module, "TILE_CHUNKS", 1)       # 32 x 32 texels: 4 tasks
    angles = np.radians(np.stack([rng.uniform(0, 80, 5), rng.uniform(0, 360, 5)], 1))
    factors = [(rng.normal(size=(25, 2)), rng.normal(size=(40 * 40, 2))) for _ in range(3)]
    write_btf(tmp_path / "m.btf", "!DFMF08FCR", angles.astype(np.float32),
              angles.astype(np.float32), 40, 40, dfmf_body(factors))
    convert_module.convert_on_cluster(tmp_path / "m.btf", tmp_path / "m.zarr", client)
    np.testing.assert_array_equal(open_btf(tmp_path / "m.zarr").to_array(),
                                  open_btf(tmp_path / "m.btf").to_array())


def test_a_client_stopped_by_sigterm_resumes_with_the_same_command(store, tmp_path):
    output = tmp_path / "rf"
    command = [sys.executable, "-m", "btfcl.cli", "fit", str(store), "--model", "rf",
               "--lobes", "1", "--starts", "1", "--iterations", "10", "--tile", "1x1",
               "-o", str(output), "--cluster", "local:1"]
    # 64 tiles: after the first few are kept, the rest take over a second here, so the signal
    # comes while the fit runs even on a loaded machine
    checkpoint = checkpoint_folder(output)
    process = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(checkpoint.rglob(f"*{SUFFIX}"))) < 2:
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) != 0
    kept = len(list(checkpoint.rglob(f"*{SUFFIX}")))
    assert not output.exists() and 2 <= kept < 64
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"checkpoint: {kept} tiles restored, {64 - kept} fitted" in done.stderr
    assert not checkpoint.exists() and read_manifest(output)["model"] == "rf"
