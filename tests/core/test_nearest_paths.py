"""Both ways ``evaluation.metrics`` finds nearest neighbours, each forced on its own: the k-d tree (its float sort
key, the search of the descent's siblings) and the measuring of every pair used for few queries, each equal to
brute force bit for bit, keys and ties included."""
import numpy as np
import pytest

from cipher.cipher_addon.core.evaluation import metrics
from cipher.cipher_addon.core.evaluation.metrics import geometry_metrics, nearest_neighbours

from .test_metrics import brute_nearest, brute_nearest_key, point_sets, slow_geometry_metrics

PATHS = {"tree": 0, "every pair": 1 << 40}
"""``BRUTE_FORCE_QUERIES`` that forces each path."""


def hard_sets():
    """Point sets beyond ``test_metrics.point_sets``: deep trees, and coordinates the tree's sort key rounds."""
    rng = np.random.default_rng(7)
    yield from point_sets()
    surface = rng.random((16000, 3)) * [4, 2, 0]                          # a flat surface: one axis of no extent
    yield "deep tree on a plane", surface[:1000] + rng.normal(scale=0.01, size=(1000, 3)), surface
    offset = np.array([1e6, -1e6, 1e6])                                    # keys rounded: ties in the sort
    yield "tiny cloud far from the origin", rng.random((1500, 3)) * 1e-9 + offset, rng.random((4000, 3)) * 1e-9 + offset
    yield "two clusters far apart", np.r_[rng.random((1000, 3)), rng.random((1000, 3)) * 1e-6 + 1e8], \
        np.r_[rng.random((3000, 3)) * 1e-6 + 1e8, rng.random((3000, 3))]


@pytest.fixture(params=list(PATHS))
def path(request, monkeypatch):
    monkeypatch.setattr(metrics, "BRUTE_FORCE_QUERIES", PATHS[request.param])
    return request.param


@pytest.mark.parametrize("name, query, points", list(hard_sets()), ids=[s[0] for s in hard_sets()])
def test_each_path_equals_brute_force(path, name, query, points):
    keys = np.random.default_rng(2).integers(0, 6, len(points)).astype(np.uint8)
    distances, nearest_keys = nearest_neighbours(query, points, keys)
    assert np.array_equal(distances, brute_nearest(query, points))
    assert np.array_equal(nearest_keys, brute_nearest_key(query, points, keys))
    assert np.array_equal(nearest_neighbours(query, points)[0], distances)


def test_ties_go_to_the_smallest_key_on_each_path(path):
    points = np.array([[0.0, 0, 0], [0.0, 0, 0], [2.0, 0, 0]] * 20)        # duplicates across the tree's leaves
    keys = np.tile([5, 3, 4], 20)
    keys[-3:] = [7, 1, 9]
    query = np.array([[0.1, 0, 0], [1.0, 0, 0], [1.9, 0, 0]])
    assert nearest_neighbours(query, points, keys)[1].tolist() == [1, 1, 4]


@pytest.mark.parametrize("name, query, points", list(hard_sets())[-3:], ids=[s[0] for s in hard_sets()][-3:])
def test_geometry_metrics_on_each_path(path, name, query, points):
    rng = np.random.default_rng(3)
    true_labels = rng.integers(0, 4, len(points))
    seen = rng.random(len(points)) < 0.7
    pred_labels = nearest_neighbours(query, points, true_labels)[1]
    assert geometry_metrics(query, points, 0.05, pred_labels, true_labels, true_seen=seen) == \
        slow_geometry_metrics(query, points, 0.05, pred_labels, true_labels, seen)


def test_the_tree_in_small_blocks(monkeypatch):
    """Queries and (query, node) pairs cut into blocks of 64: the bounds carried from block to block stay exact."""
    monkeypatch.setattr(metrics, "BRUTE_FORCE_QUERIES", 0)
    monkeypatch.setattr(metrics, "BLOCK", 64)
    name, query, points = next(s for s in hard_sets() if s[0] == "clustered")
    keys = np.random.default_rng(4).integers(0, 3, len(points))
    distances, nearest_keys = nearest_neighbours(query, points, keys)
    assert np.array_equal(distances, brute_nearest(query, points))
    assert np.array_equal(nearest_keys, brute_nearest_key(query, points, keys))
    assert len(metrics._KDTree(points).nearest_d2(np.zeros((0, 3)))[0]) == 0
