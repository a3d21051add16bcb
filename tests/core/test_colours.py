"""Colours of semantic features (Colour By Label and Features), against the class table and a reference PCA."""
import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.cipher_addon.core.base.labels import NUM_CLASSES
from cipher.cipher_addon.core.semantics.colours import LABEL_COLOURS, LABEL_FEATURES, feature_colours


def first_component(x):
    """The projection of the centred (M, F) ``x`` on its direction of largest variance (eigenvector of the
    covariance), sign free."""
    x = x - x.mean(0)
    _, vectors = np.linalg.eigh(x.T @ x)
    return x @ vectors[:, -1]


def test_label_colours_are_the_class_colours_of_the_most_likely_class():
    rng = np.random.default_rng(0)
    probabilities = rng.dirichlet(np.ones(NUM_CLASSES), size=200)
    f = np.concatenate([probabilities, rng.normal(size=(200, 5))], axis=1)
    got = feature_colours(f, "LABEL")
    expected = np.array([LABEL_COLOURS[int(np.argmax(p))] for p in probabilities]) / 255.0
    assert LABEL_FEATURES == NUM_CLASSES and got.dtype == np.float32 and got.shape == (200, 3)
    np.testing.assert_allclose(got, expected, atol=1e-7)


def test_features_mode_is_a_normalised_pca_of_the_features_after_the_class_probabilities():
    rng = np.random.default_rng(1)
    f = np.concatenate([rng.dirichlet(np.ones(NUM_CLASSES), size=300),
                        rng.normal(size=(300, 6)) * [4, 2, 1, 0.5, 0.2, 0.1]], axis=1)
    c = feature_colours(f, "FEATURES")
    assert c.shape == (300, 3) and c.dtype == np.float32
    np.testing.assert_allclose(c.min(0), 0.0, atol=1e-6)
    np.testing.assert_allclose(c.max(0), 1.0, atol=1e-6)
    assert abs(np.corrcoef(c[:, 0], first_component(f[:, NUM_CLASSES:]))[0, 1]) > 0.9999
    f[:, :NUM_CLASSES] = rng.dirichlet(np.ones(NUM_CLASSES), size=300)  # other probabilities: the same colours
    np.testing.assert_allclose(feature_colours(f, "FEATURES"), c, atol=1e-6)


def test_features_mode_uses_all_features_when_fewer_than_ten():
    f = np.random.default_rng(0).normal(size=(40, 4)) * [5, 2, 1, 0.1]
    c = feature_colours(f, "FEATURES")
    assert c.shape == (40, 3) and c.min() >= 0 and c.max() <= 1
    assert abs(np.corrcoef(c[:, 0], first_component(f))[0, 1]) > 0.9999


def test_each_component_points_along_its_largest_loading():
    x = np.random.default_rng(2).normal(size=(100, 3)) * [3, 1, 0.3]
    c = feature_colours(x, "FEATURES")
    for k in range(3):  # component k is mostly feature k (the largest spread first), and grows with it
        assert np.corrcoef(c[:, k], x[:, k])[0, 1] > 0.95
    np.testing.assert_allclose(feature_colours(-x, "FEATURES"), 1 - c, atol=1e-6)  # negated data: mirrored


def test_constant_and_missing_channels():
    assert np.all(feature_colours(np.ones((5, 3)), "FEATURES") == 0.5)
    two = feature_colours(np.random.default_rng(3).normal(size=(20, 2)), "FEATURES")
    assert np.all(two[:, 2] == 0.0) and two[:, :2].max() == pytest.approx(1.0)  # 2 features: 2 components
    assert feature_colours(np.zeros((0, 4)), "FEATURES").shape == (0, 3)


def test_modes_the_features_cannot_give_are_config_errors():
    with pytest.raises(ConfigError, match="9 class probabilities.*this file has 1 feature$"):
        feature_colours(np.zeros((3, 1)), "LABEL")
    with pytest.raises(ConfigError, match="has none"):
        feature_colours(None, "FEATURES")
    with pytest.raises(ConfigError, match="mode must be LABEL or FEATURES"):
        feature_colours(np.zeros((3, 12)), "RGB")
