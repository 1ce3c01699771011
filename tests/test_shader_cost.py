"""Shader costs: instruction counting on SPIR-V text, and per-model counts that follow the
structure of the GLSL runtime."""

import itertools
import math
import shutil

import numpy as np
import pytest
from conftest import random_btf
from gl_support import shader_tools

from btfcl.core.errors import BtfclError
from btfcl.glsl.shader_cost import count_operations, shader_cost
from btfcl.models import fit_model
from btfcl.output.model import read_manifest, write_model


@pytest.fixture(scope="module")
def manifests(tmp_path_factory):
    """Manifests of LAF with 1 to 3 lobes, PCA with 4 and 8 components, LPCA with 4."""
    folder = tmp_path_factory.mktemp("costs")
    btf = random_btf(np.random.default_rng(7), views=5, lights=9, height=4, width=4)
    fits = {f"laf{k}": fit_model("laf", btf, lobes=k, starts=1, iterations=3) for k in (1, 2, 3)}
    fits.update({f"pca{k}": fit_model("pca", btf, components=k) for k in (4, 8)})
    fits["lpca4"] = fit_model("lpca", btf, clusters=2, components=4, training_texels=0,
                              iterations=2)
    for name, output in fits.items():
        write_model(output, folder / name)
    return {name: read_manifest(folder / name) for name in fits}


def test_count_operations_sorts_opcodes():
    text = """; SPIR-V
               OpCapability Shader
         %12 = OpLoad %float %x
         %13 = OpFMul %float %12 %12
         %14 = OpImageFetch %v4float %img %coord Lod %int_0
         %15 = OpExtInst %float %1 Pow %13 %12
         %16 = OpCompositeExtract %float %14 0
         %17 = OpFOrdLessThan %bool %16 %13
         %18 = OpImageSampleImplicitLod %v4float %s %uv
               OpSelectionMerge %20 None
               OpStore %out %18"""
    assert count_operations(text) == (2, 3)


def test_lafortune_cost_is_linear_in_lobes(manifests):
    shader_tools()
    costs = [shader_cost(manifests[f"laf{k}"]) for k in (1, 2, 3)]
    for k, cost in zip((1, 2, 3), costs, strict=True):
        # albedo slots rho_d, rho_s and one slot per lobe, fetched for every light
        assert (cost.fixed_tex, cost.per_light_tex) == (0, 2 + k)
    steps = {b.per_light_alu - a.per_light_alu for a, b in itertools.pairwise(costs)}
    assert len(steps) == 1 and steps.pop() > 0


@pytest.mark.parametrize("components", [4, 8])
def test_pca_fetches_follow_the_runtime(manifests, components):
    shader_tools()
    cost = shader_cost(manifests[f"pca{components}"])
    quads = math.ceil(components / 4)
    # 2 directions x (lookup cell, its first candidate, 3 triangle entries); per view vertex:
    # the mean image and its scale, 3 light weights per quad of components and one
    # Eigen-Texture per component
    assert cost.per_light_tex == 10 + 3 * (2 + 3 * quads + components)
    assert cost.tex(lights=2) == 2 * cost.per_light_tex + cost.fixed_tex


def test_lpca_fetches_follow_the_runtime(manifests):
    shader_tools()
    cost = shader_cost(manifests["lpca4"])
    # direction lookups, the cluster index, one weight slot, 9 (view, light) bases per
    # component and for the mean
    assert cost.per_light_tex == 10 + 1 + 1 + 9 * 5


def test_missing_tools_are_named(manifests, monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(BtfclError, match="glslangValidator"):
        shader_cost(manifests["laf1"])
