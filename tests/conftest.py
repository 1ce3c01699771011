"""Shared fixtures: fresh random generators (seed printed on failure) and small BTFs."""

import secrets

import numpy as np
import pytest

from btfcl import Btf, DirectionSet
from btfcl.compute.device import PROFILES, Device, get_device


@pytest.fixture
def rng(request) -> np.random.Generator:
    """A generator with a fresh seed per test; the seed is printed so failures reproduce."""
    seed = secrets.randbits(32)
    print(f"random seed for {request.node.name}: {seed}")
    return np.random.default_rng(seed)


@pytest.fixture(params=sorted(PROFILES))
def device(request) -> Device:
    """The device btfcl uses ($BTFCL_DEVICE, else PoCL's CPU device) under each launch
    profile: on PoCL, the GPU profile's vector widths and work-groups run on the CPU, so a GPU
    executes tested code (benchmarks/gpu_check.sh runs these tests on the GPU itself)."""
    return get_device(f"@{request.param}")


def random_directions(rng: np.random.Generator, count: int, name: str = "random",
                      max_theta: float = 80.0) -> DirectionSet:
    """``count`` random directions with theta up to ``max_theta`` degrees, pole included."""
    theta = np.concatenate([[0.0], rng.uniform(2.0, max_theta, count - 1)])
    phi = np.concatenate([[0.0], rng.uniform(0.0, 360.0, count - 1)])
    return DirectionSet(theta, phi, name)


def random_btf(rng: np.random.Generator, views: int = 5, lights: int = 6, height: int = 7,
               width: int = 9) -> Btf:
    """A small BTF of random positive values over random direction sets."""
    data = rng.uniform(0.0, 2.0, (views, lights, height, width, 3)).astype(np.float32)
    return Btf.from_array(data, random_directions(rng, views, "views"),
                          random_directions(rng, lights, "lights"),
                          provenance={"origin": "random test data"})


def exponent_variable(n: np.ndarray) -> np.ndarray:
    """The fitted variable u of lobe exponent n (the inverse of btfcl.models.lobes.exponent),
    n clipped into the open range (0, EXPONENT_MAX)."""
    from btfcl.models.lobes import EXPONENT_MAX

    n = np.clip(np.asarray(n, dtype=np.float64), 1e-6, EXPONENT_MAX * (1 - 1e-6))
    return np.log(n / (EXPONENT_MAX - n))
