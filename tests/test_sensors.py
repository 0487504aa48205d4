import numpy as np

from simgen.recipe import SensorConfig
from simgen.sensors import apply_depth_model, apply_mask_noise, depth_discontinuities


def _step_depth():
    depth = np.full((120, 160), 1.0, np.float32)
    depth[:, 80:] = 0.7  # a 30 cm depth jump at column 80
    return depth


def test_clean_model_is_identity():
    d = _step_depth()
    out = apply_depth_model(d, SensorConfig(depth_model="clean"), np.random.default_rng(0))
    assert np.array_equal(out, d) and out is not d


def test_discontinuities_found_at_the_jump_only():
    edges = depth_discontinuities(_step_depth(), 0.02)
    assert edges[:, 79:81].all()
    assert not edges[:, :79].any() and not edges[:, 81:].any()


def test_kinect_model_statistics():
    d = _step_depth()
    cfg = SensorConfig(depth_model="kinect", gamma_shape=1000.0, correlated_noise_std=0.002, edge_dropout=1.0, random_dropout=0.01)
    out = apply_depth_model(d, cfg, np.random.default_rng(1))
    assert np.all(out[:, 79:81] == 0), "depth discontinuities must lose their returns"
    valid = out > 0
    assert 0.005 < 1 - valid[:, :70].mean() < 0.02, "random dropout rate"
    err = (out - d)[valid]
    assert abs(err.mean()) < 0.002
    # gamma noise std ~ d / sqrt(k) = 1/sqrt(1000) ~ 3 cm at 1 m; plus 2 mm correlated noise
    assert 0.02 < np.std(err[np.abs(err) < 0.2]) < 0.04
    # the correlated field is smooth: neighbouring pixels share most of it
    field_only = apply_depth_model(d, SensorConfig(depth_model="kinect", gamma_shape=1e9, random_dropout=0.0, edge_dropout=0.0), np.random.default_rng(2)) - d
    a, b = field_only[:, 10:70].ravel(), field_only[:, 11:71].ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.9


def test_depth_model_uses_given_rng_only():
    cfg = SensorConfig(depth_model="kinect")
    a = apply_depth_model(_step_depth(), cfg, np.random.default_rng(5))
    b = apply_depth_model(_step_depth(), cfg, np.random.default_rng(5))
    c = apply_depth_model(_step_depth(), cfg, np.random.default_rng(6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_mask_noise_grows_or_shrinks_by_at_most_max_pixels():
    ids = np.zeros((100, 100), np.int32)
    ids[30:70, 30:70] = 1
    depth = np.ones((100, 100), np.float32)
    sizes = set()
    for seed in range(20):
        out = apply_mask_noise(ids, depth, 3, np.random.default_rng(seed))
        rows, cols = np.nonzero(out == 1)
        width = cols.max() - cols.min() + 1
        assert 40 - 6 <= width <= 40 + 6
        sizes.add(int(width))
    assert len(sizes) > 2, "mask noise must actually vary"
    assert np.array_equal(apply_mask_noise(ids, depth, 0, np.random.default_rng(0)), ids)


def test_mask_noise_nearer_instance_wins_overlap():
    ids = np.zeros((60, 60), np.int32)
    ids[10:50, 10:30] = 1
    ids[10:50, 30:50] = 2
    depth = np.where(ids == 1, 0.5, 1.0).astype(np.float32)  # instance 1 is nearer
    checked = 0
    for seed in range(40):
        # apply_mask_noise draws one radius per instance, in increasing id order
        r1, r2 = np.random.default_rng(seed).integers(-2, 3, size=2)
        out = apply_mask_noise(ids, depth, 2, np.random.default_rng(seed))
        if r1 >= 0 and r2 > 0:  # 1 keeps its pixels, 2 grows into them: the nearer must stay on top
            assert np.all(out[ids == 1] == 1), f"seed {seed}: the farther mask covered the nearer one"
            checked += 1
    assert checked >= 3
