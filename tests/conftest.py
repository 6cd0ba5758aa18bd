"""Shared fixtures: one Taichi runtime (CPU) per test session, small analytic scenes, concurrent Python runs."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest

from physgaia_env.geometry import Box, HalfSpace, Transformed
from physgaia_env.materials import ElasticMaterial
from physgaia_env.render.camera import CameraRig
from physgaia_env.render.primitives import PointLight
from physgaia_env.runtime import ensure_taichi
from physgaia_env.scene import Body, BodyForce, Collider, Scene


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    """Every test runs on the CPU backend, initialised once. (Restarting Taichi per module, so
    that each module's kernels had a fresh process's cache keys, made a cold run slower: 1,338
    against 1,075 s, as each restart also empties the env pool that later modules reuse.)"""
    ensure_taichi("cpu")


def block_scene(
    *,
    youngs_modulus_pa: float = 1e4,
    poissons_ratio: float = 0.3,
    shear_viscosity_pa_s: float = 0.0,
    half_extent_m: float = 0.1,
    centre=(0.0, 0.3, 0.0),
    velocity=(0.0, 0.0, 0.0),
    spin=(0.0, 0.0, 0.0),
    ground: bool = True,
    ground_friction: float = 0.0,
    gravity=(0.0, -9.81, 0.0),
    domain_half_m: float = 0.25,
    domain_height_m: float = 0.5,
) -> Scene:
    """One elastic cube over (optionally) a frictionless ground: the analytic test bed."""
    colliders = (Collider("ground", HalfSpace((0.0, 1.0, 0.0), 0.0), friction=ground_friction),) if ground else ()
    return Scene(
        name="Block",
        materials={"block": ElasticMaterial(youngs_modulus_pa, poissons_ratio, 1000.0, shear_viscosity_pa_s)},
        bodies=(
            Body(
                "block",
                Transformed(Box((half_extent_m,) * 3), centre),
                "block",
                initial_velocity_m_s=velocity,
                initial_angular_velocity_rad_s=spin,
            ),
        ),
        colliders=colliders,
        actuators=(BodyForce("push", "block"),),
        camera_rig=CameraRig(target=(0.0, 0.2, 0.0), radius_m=1.2, height_m=0.5, fov_y_deg=40.0),
        lights=(PointLight((1.0, 2.0, 1.0), intensity=4.0),),
        domain_lo_m=(-domain_half_m, -0.02, -domain_half_m),
        domain_hi_m=(domain_half_m, domain_height_m, domain_half_m),
        gravity_m_s2=gravity,
        duration_s=10.0,
    )


@pytest.fixture
def make_block_scene():
    return block_scene


def finite(*arrays: np.ndarray) -> bool:
    return all(np.isfinite(a).all() for a in arrays)


def run_pythons(*argvs: list[str], timeout: float = 1200.0) -> list[subprocess.CompletedProcess]:
    """Run ``python ARGV`` for each argument list at once (text output captured) and wait for all.

    Each such child spends most of its time importing and loading kernels on one core, so tests
    that compare several fresh processes start them together instead of one after the other. A
    child still running when another times out (or the test is interrupted) is killed.
    """
    processes = [subprocess.Popen([sys.executable, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for argv in argvs]
    try:
        outputs = [process.communicate(timeout=timeout) for process in processes]
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.communicate()
    return [subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)
            for process, (stdout, stderr) in zip(processes, outputs)]


def start_in_own_session(command: list[str]) -> subprocess.Popen:
    """Start `command` in a session of its own (output piped, stderr into stdout) with SIGINT at its
    default action: a shell that starts the tests in the background ignores SIGINT, and children
    would inherit that, so an interrupt test's child would run to the end."""
    return subprocess.Popen(command, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
