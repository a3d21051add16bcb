"""The renderer's orderings and bounds (cipher_addon.core.splats.render): equal depths composite in index order as
in the brute-force reference, the 32-bit tile ids of large images give the image the 16-bit ones give, and a
negative near plane is refused."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cipher.cipher_addon.core.base.conventions import intrinsics
from cipher.cipher_addon.core.splats.render import render

from .test_render import _rel, _render, _torch, random_scene, reference


def test_equal_depths_composite_in_index_order():
    """Depths sorted as their bit patterns (a stable radix sort): Gaussians at exactly the same depth, overlapping
    with different colours, composite in index order, as the reference's stable sort does."""
    s, K, _ = random_scene(6)
    w2c = np.eye(4)                                               # camera z = the means' z, exactly
    s["means"][12:20] = np.column_stack([np.linspace(-0.2, 0.2, 8), np.linspace(0.1, -0.1, 8), np.full(8, 3.0)])
    s["opacities"][12:20] = 0.7
    ref = reference(s, K, w2c, 24, 16)
    for dtype in (torch.float64, torch.float32):
        out = _render(_torch(s, dtype), K, w2c, 24, 16)
        for key in ("rgb", "alpha", "depth"):
            assert _rel(out[key].numpy(), ref[key]) < (1e-9 if dtype == torch.float64 else 1e-4), (key, dtype)
    # the same Gaussians in the other order give another image: the order is the index order, not arbitrary
    flip = {k: v.copy() for k, v in s.items()}
    for k in flip:
        flip[k][12:20] = s[k][12:20][::-1]
    assert _rel(reference(flip, K, w2c, 24, 16)["rgb"], ref["rgb"]) > 1e-3


def test_large_image_tile_ids_beyond_16_bits():
    """1024x520 in 4-pixel tiles is 33,280 tiles (32-bit ids); in 8-pixel tiles 8,320 (16-bit): same image."""
    rng = np.random.default_rng(4)
    width, height, n = 1024, 520, 400
    K = intrinsics(600.0, 600.0, width / 2 - 0.5, height / 2 - 0.5)
    z = rng.uniform(2.0, 6.0, n)
    uv = rng.uniform([0, 0], [width, height], (n, 2))
    g = {"means": np.column_stack([(uv[:, 0] - K[0, 2]) / 600 * z, (uv[:, 1] - K[1, 2]) / 600 * z, z]),
         "scales": rng.uniform(0.005, 0.05, (n, 3)), "rotations": rng.normal(size=(n, 4)),
         "opacities": rng.uniform(0.3, 0.95, n), "colours": rng.uniform(0, 1, (n, 3))}
    t = _torch(g)
    small, large = (_render(t, K, np.eye(4), width, height, tile=ts) for ts in (4, 8))
    assert small["alpha"].max() > 0.5
    for key in ("rgb", "alpha", "depth"):
        np.testing.assert_allclose(small[key].numpy(), large[key].numpy(), rtol=0, atol=1e-12, err_msg=key)


def test_negative_near_plane_is_refused():
    s, K, w2c = random_scene(0)
    t = _torch(s)
    with pytest.raises(ValueError, match="near must be >= 0"):
        render(t["means"], t["scales"], t["rotations"], t["opacities"], t["colours"], K, w2c, 24, 16, near=-0.1)
