"""Every Blender test: the extension registered once per module, a factory-empty file per test."""
import bpy
import pytest

import cipher


@pytest.fixture(scope="module", autouse=True)
def addon():
    cipher.register()
    yield
    cipher.unregister()


@pytest.fixture(autouse=True)
def empty_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
