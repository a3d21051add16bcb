"""What a user sees after a Gaussian import (headless bpy): the new object active and selected, the 3D views
switched to where the colours show, and the colours in Cycles and EEVEE renders."""
import bpy
import numpy as np
import pytest

from cipher.cipher_addon.blender import import_gaussians as imp
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians

RED, BLUE = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)


def two_gaussians(path):
    """A red Gaussian at x = -0.5 and a blue one at x = +0.5 (base colours, display values), 0.3 m round."""
    colours = np.array([RED, BLUE])
    write_gaussians(path, Gaussians(means=np.array([[-0.5, 0, 0], [0.5, 0, 0]], np.float32),
                                    scales=np.full((2, 3), 0.3, np.float32),
                                    rotations=np.tile(np.float32([1, 0, 0, 0]), (2, 1)),
                                    opacities=np.ones(2, np.float32),
                                    sh=((colours - 0.5) / SH_C0).astype(np.float32)[:, None, :]))
    return path


def views_3d():
    return [space for window in bpy.context.window_manager.windows for area in window.screen.areas
            if area.type == "VIEW_3D" for space in area.spaces if space.type == "VIEW_3D"]


def render_pixels(tmp_path, engine):
    """(H, W, 4) pixels of a 64x32 render of the scene by ``engine``, looking along +Y at the origin."""
    scene = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0.0, -4.0, 0.0), (np.pi / 2, 0.0, 0.0)
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 32, 100
    scene.view_settings.view_transform = "Standard"  # the splat's own colour (see import_gaussians)
    scene.render.engine = engine
    if engine == "CYCLES":
        scene.cycles.samples = 4
    else:
        scene.eevee.taa_render_samples = 1
    scene.render.filepath = str(tmp_path / f"{engine}.png")
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(scene.render.filepath)
    return np.array(image.pixels[:]).reshape(32, 64, 4)


def test_the_import_is_active_and_selected_alone(tmp_path):
    mesh = bpy.data.meshes.new("cube")
    cube = bpy.data.objects.new("Cube", mesh)
    bpy.context.scene.collection.objects.link(cube)
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    ob = imp.import_gaussians(two_gaussians(tmp_path / "two.ply")).object
    layer = bpy.context.view_layer
    assert layer.objects.active == ob
    assert [o.name for o in layer.objects if o.select_get()] == [ob.name]


def material_preview_offered(space) -> bool:
    """Whether this Blender offers Material Preview (the 4.5 module without a GPU does not)."""
    try:
        space.shading.type = "MATERIAL"
    except TypeError:
        return False
    return True


def test_solid_views_switch_to_material_preview_and_others_stay(tmp_path):
    (view,) = views_3d()                                                 # the factory file's one 3D view
    offered = material_preview_offered(view)
    view.shading.type = "WIREFRAME"                                      # the user's choice: left alone
    imp.import_gaussians(two_gaussians(tmp_path / "two.ply"))
    assert view.shading.type == "WIREFRAME"
    view.shading.type = "SOLID"
    imp.import_gaussians(tmp_path / "two.ply")
    assert view.shading.type == ("MATERIAL" if offered else "SOLID")
    assert imp.show_colours(bpy.context.scene) == 0                      # nothing left that can switch


@pytest.mark.parametrize("display", ["ELLIPSOIDS", "POINTS"])
def test_cycles_renders_each_gaussians_colour(tmp_path, display):
    imp.import_gaussians(two_gaussians(tmp_path / "two.ply"), imp.ImportOptions(display=display))
    px = render_pixels(tmp_path, "CYCLES")
    np.testing.assert_allclose(px[16, 16, :3], RED, atol=0.05)           # left: the red Gaussian
    np.testing.assert_allclose(px[16, 48, :3], BLUE, atol=0.05)          # right: the blue one


@pytest.mark.slow
def test_eevee_renders_each_gaussians_colour(tmp_path):
    """EEVEE (Material Preview's engine) draws the colours too (slow here: software GL compiles its shaders)."""
    imp.import_gaussians(two_gaussians(tmp_path / "two.ply"))
    ids = bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
    px = render_pixels(tmp_path, next(e for e in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE") if e in ids))
    np.testing.assert_allclose(px[16, 16, :3], RED, atol=0.05)
    np.testing.assert_allclose(px[16, 48, :3], BLUE, atol=0.05)
