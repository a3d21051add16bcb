"""base.optional's thread settings: numpy's OpenBLAS single-threaded within blas_single_threaded and restored after
(skipped where numpy bundles no OpenBLAS), the same products either way; torch imported in the background."""
import sys

import numpy as np
import pytest

from cipher.cipher_addon.core.base import optional


def test_blas_single_threaded_sets_and_restores_openblas_threads():
    functions = optional._numpy_blas_threads()
    if functions is None:
        pytest.skip("this numpy bundles no OpenBLAS")
    setter, getter = functions
    before = getter()
    setter(2)
    try:
        a = np.random.default_rng(0).normal(size=(300, 300))
        outside = a @ a
        with optional.blas_single_threaded():
            assert getter() == 1
            inside = a @ a
        assert getter() == 2
        np.testing.assert_allclose(inside, outside, rtol=1e-12, atol=1e-12)
    finally:
        setter(before)


def test_import_torch_in_background_imports_it_once():
    if not optional.torch_available():
        assert optional.import_torch_in_background() is None
        return
    thread = optional.import_torch_in_background()
    if thread is not None:
        thread.join()
    assert "torch" in sys.modules and optional.import_torch_in_background() is None
