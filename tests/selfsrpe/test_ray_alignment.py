"""Depth alignment along the viewing rays (selfsrpe.registration.ray_alignment) and its use in ICP's polish."""

from __future__ import annotations

import numpy as np
import pytest

from selfsrpe.estimators.icp import IcpConfig, IcpEstimator
from selfsrpe.registration.ray_alignment import along_ray_offset, shift_along_ray
from tests.selfsrpe.test_icp import prior, render, table_pose


def sphere(centre, radius: float, count: int = 2000):
    """Fibonacci points on a sphere and their outward normals."""
    i = np.arange(count) + 0.5
    polar, azimuth = np.arccos(1 - 2 * i / count), np.pi * (1 + 5 ** 0.5) * i
    n = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], 1)
    return np.asarray(centre) + radius * n, n


def observe(surface, normals, offset, noise, rng, outliers=0.0):
    """The camera-facing points moved along their rays by ``offset`` plus zero-mean noise (metres)."""
    rays = surface / np.linalg.norm(surface, axis=1, keepdims=True)
    front = (normals * -rays).sum(1) > 0.1
    p, r = surface[front], rays[front]
    shift = offset + noise * rng.standard_normal(len(p))
    far = rng.random(len(p)) < outliers
    shift[far] += 0.5  # mask bleeding onto the background far behind
    return p + shift[:, None] * r


@pytest.mark.parametrize("offset", [-0.012, 0.0, 0.008])
def test_the_offset_of_a_noisy_shell_is_recovered(offset):
    rng = np.random.default_rng(0)
    surface, normals = sphere([0.05, -0.03, 0.8], 0.05)
    points = observe(surface, normals, offset, noise=0.02, rng=rng, outliers=0.05)
    found = along_ray_offset(points, surface, normals)
    assert found == pytest.approx(offset, abs=0.002), found  # noise 2 cm, 5 % outliers 50 cm behind


def test_undefined_offsets_are_none_and_the_shift_runs_along_the_ray():
    surface, normals = sphere([0.0, 0.0, 0.8], 0.05)
    points = observe(surface, normals, 0.0, 0.0, np.random.default_rng(0))
    back = (normals * surface).sum(1) > 0
    assert along_ray_offset(points, surface[back], normals[back]) is None  # nothing faces the camera
    assert along_ray_offset(points[:5], surface, normals) is None  # too few observed points
    assert along_ray_offset(points + np.array([0.0, 0.0, 1.0]), surface, normals) is None  # all beyond the window
    t = np.array([0.1, -0.2, 0.9])
    moved = shift_along_ray(t, 0.01)
    assert np.linalg.norm(moved) == pytest.approx(np.linalg.norm(t) + 0.01)
    assert np.allclose(np.cross(moved, t), 0.0)


def test_polish_with_ray_alignment_undoes_an_offset_along_the_ray():
    """A can seen through kinect-like noise (3 % of the depth along the rays), posed 1.5 cm too near the
    camera: alignment alone (no ICP iterations) brings the centre back within 4 mm; off, nothing moves."""
    R, t = table_pose(45.0, 30.0, 10.0)
    s = 0.2
    points, normals, _, _, _ = render("can", R, t, s, num_points=1500)
    rng = np.random.default_rng(1)
    noisy = points * rng.gamma(1000.0, 1.0 / 1000.0, size=(len(points), 1))
    start = shift_along_ray(t, -0.015)
    estimator = IcpEstimator(IcpConfig(seed=0))
    kept = estimator.polish(noisy, None, "can", {"can": prior("can")}, R[None], start[None], np.array([s]),
                            iterations=0)
    np.testing.assert_allclose(kept.translation, start)
    aligned = estimator.polish(noisy, None, "can", {"can": prior("can")}, R[None], start[None], np.array([s]),
                               iterations=0, ray_alignment=True)
    assert np.linalg.norm(aligned.translation - t) < 0.004, aligned.translation - t
    np.testing.assert_array_equal(aligned.rotation, R)
    assert aligned.scale == pytest.approx(s)


def test_icp_with_ray_alignment_centres_its_noisy_estimate():
    """ICP on a can seen through kinect-like noise (3 % of the depth along the rays) sits too near the
    camera; with ``ray_alignment`` the same registration moves only along the ray, nearer the truth
    (by half here: ICP's own scale and rotation errors remain)."""
    R, t = table_pose(45.0, 100.0, 40.0)
    points, normals, _, _, _ = render("can", R, t, 0.2, num_points=1500)
    noisy = points * np.random.default_rng(2).gamma(1000.0, 1.0 / 1000.0, size=(len(points), 1))
    priors = {"can": prior("can")}
    plain = IcpEstimator(IcpConfig(seed=0)).estimate_instance(noisy, None, "can", 1, priors,
                                                              rng=np.random.default_rng(0))
    aligned = IcpEstimator(IcpConfig(seed=0, ray_alignment=True)).estimate_instance(noisy, None, "can", 1, priors,
                                                                                    rng=np.random.default_rng(0))
    np.testing.assert_array_equal(aligned.rotation, plain.rotation)
    assert aligned.scale == plain.scale
    moved = aligned.translation - plain.translation
    assert np.allclose(np.cross(moved, plain.translation), 0.0, atol=1e-9)  # along the ray only
    ray = t / np.linalg.norm(t)
    before, after = (plain.translation - t) @ ray, (aligned.translation - t) @ ray
    print(f"along-ray error: {100 * before:.2f} cm without, {100 * after:.2f} cm with the alignment")
    assert abs(after) < abs(before) - 0.005, (before, after)  # seen: -1.64 cm without, -0.85 cm with
