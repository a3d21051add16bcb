"""What a user sees after a Gaussian import (headless bpy): the new object active and selected, the 3D views
left as they were, the colours in Solid shading (Workbench, through the palette's materials) and in Cycles and
EEVEE renders (exact)."""
from pathlib import Path

import bpy
import numpy as np
import pytest

from cipher.cipher_addon.blender import import_gaussians as imp
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians, write_gaussians
from cipher.cipher_addon.core.splats.display import PALETTE_SIZE, colour_palette, oklab_from_linear, srgb_to_linear

RED, BLUE = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
DONUT = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "gaussians_sh0" / "donut_fused.ply"


def gaussians_file(path, means, colours, std=0.3):
    """Round Gaussians of std dev ``std`` m at (N, 3) ``means`` with (N, 3) base colours (display values)."""
    n = len(means)
    write_gaussians(path, Gaussians(means=np.asarray(means, np.float32), scales=np.full((n, 3), std, np.float32),
                                    rotations=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
                                    opacities=np.ones(n, np.float32),
                                    sh=((np.asarray(colours) - 0.5) / SH_C0).astype(np.float32)[:, None, :]))
    return path


def two_gaussians(path):
    """A red Gaussian at x = -0.5 and a blue one at x = +0.5 (base colours, display values), 0.3 m round."""
    return gaussians_file(path, [[-0.5, 0, 0], [0.5, 0, 0]], [RED, BLUE])


def views_3d():
    return [space for window in bpy.context.window_manager.windows for area in window.screen.areas
            if area.type == "VIEW_3D" for space in area.spaces if space.type == "VIEW_3D"]


def render_pixels(tmp_path, engine, name="render", size=(64, 32), ortho_scale=None):
    """(H, W, 4) pixels (bottom row first) of a ``size`` render of the scene by ``engine``, looking along +Y at
    the origin from 4 m (perspective, or orthographic ``ortho_scale`` m wide)."""
    scene = bpy.context.scene
    if scene.camera is None:
        scene.camera = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
        scene.collection.objects.link(scene.camera)
        scene.camera.location, scene.camera.rotation_euler = (0.0, -4.0, 0.0), (np.pi / 2, 0.0, 0.0)
    if ortho_scale:
        scene.camera.data.type, scene.camera.data.ortho_scale = "ORTHO", ortho_scale
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage, scene.render.dither_intensity = 100, 0.0  # no noise on the 8-bit file
    scene.render.engine = engine
    if engine == "CYCLES":
        scene.cycles.samples = 4
    elif engine != SOLID:
        scene.eevee.taa_render_samples = 1
    scene.render.filepath = str(tmp_path / f"{name}-{engine}.png")
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(scene.render.filepath)
    return np.array(image.pixels[:]).reshape(size[1], size[0], 4)


def standard_view():
    """The Standard view transform: a render shows the splat's own colour (see import_gaussians)."""
    bpy.context.scene.view_settings.view_transform = "Standard"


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


def test_the_import_leaves_the_views_shading_as_it_was(tmp_path):
    (view,) = views_3d()                                                 # the factory file's one 3D view
    two_gaussians(tmp_path / "two.ply")
    for shading in ("WIREFRAME", "SOLID"):
        view.shading.type = shading
        imp.import_gaussians(tmp_path / "two.ply")
        assert view.shading.type == shading
    assert view.shading.color_type == "MATERIAL"                         # Solid as it is set by default


# ------------------------------------------------------------------------------------------------ Solid
SOLID = "BLENDER_WORKBENCH"
"""The engine of Solid shading; a render by it follows ``scene.display.shading``."""


@pytest.mark.parametrize("display", imp.DISPLAYS)
def test_solid_shading_as_set_by_default_shows_each_gaussians_colour(tmp_path, display):
    """Solid as set by default (colour: the material's; studio light) draws the red Gaussian as it draws red (Single
    colour red, the same light and view) and the blue one as blue (both were grey before the palette)."""
    imp.import_gaussians(two_gaussians(tmp_path / "two.ply"), imp.ImportOptions(display=display))
    shading = bpy.context.scene.display.shading
    assert (shading.color_type, shading.light) == ("MATERIAL", "STUDIO")  # the defaults, left so
    px = render_pixels(tmp_path, SOLID)
    shading.color_type = "SINGLE"
    for colour, column in ((RED, 16), (BLUE, 48)):
        shading.single_color = srgb_to_linear(colour)
        drawn_as = render_pixels(tmp_path, SOLID, name=f"single-{column}")
        np.testing.assert_allclose(px[16, column, :3], drawn_as[16, column, :3], atol=2 / 255)
        assert np.argmax(px[16, column, :3]) == np.argmax(colour)


def test_solid_shading_shows_each_gaussian_in_its_palette_colour(tmp_path):
    """64 Gaussians of random colours on an 8 x 8 grid, seen flat (unlit, Standard view): each one's pixel is its
    palette entry's colour, and that colour is near its own (Oklab distance at most 0.12, mean 0.04)."""
    rng = np.random.default_rng(5)
    colours = rng.uniform(0, 1, (64, 3))
    grid = np.arange(8) - 3.5                                            # metres, 16 px each below
    means = np.stack(np.meshgrid(grid, [0.0], grid, indexing="ij"), -1).reshape(64, 3)
    ob = imp.import_gaussians(gaussians_file(tmp_path / "grid.ply", means, colours, std=0.15)).object
    bpy.context.scene.display.shading.light = "FLAT"
    standard_view()
    px = render_pixels(tmp_path, SOLID, size=(128, 128), ortho_scale=8.0)
    entries = np.empty(64, np.int32)
    ob.data.attributes[imp.PALETTE_ATTRIBUTE].data.foreach_get("value", entries)
    modifier = ob.modifiers[0]
    palette = np.array([modifier[modifier.node_group.interface.items_tree[imp.palette_input(k)].identifier]
                        .diffuse_color[:3] for k in range(entries.max() + 1)])
    assert len(palette) == PALETTE_SIZE                              # 64 colours: the palette is full
    columns, rows = ((means[:, 0] + 4) * 16).astype(int), ((means[:, 2] + 4) * 16).astype(int)
    shown = palette[entries]
    np.testing.assert_allclose(px[rows, columns, :3], linear_to_srgb(shown), atol=4 / 255)  # 4.2: 3/255 off
    error = np.linalg.norm(oklab_from_linear(shown) - oklab_from_linear(srgb_to_linear(colours)), axis=1)
    assert error.max() <= 0.12 and error.mean() <= 0.04, (error.max(), error.mean())  # 0.083, 0.032 measured


def linear_to_srgb(c):
    c = np.clip(c, 0, 1)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def test_the_palette_fits_real_colours_better_than_a_fixed_grid_twice_its_size():
    """The real donut splat's 45,624 colours: the 32-entry palette's mean Oklab error is under that of the 64
    colours of a 4 x 4 x 4 sRGB grid, and under 0.04 (0.031 measured); each entry is used; the same colours give
    the same palette."""
    srgb = read_gaussians(DONUT).colours
    palette, entries = colour_palette(srgb)
    lab = oklab_from_linear(srgb_to_linear(srgb))
    error = np.linalg.norm(oklab_from_linear(palette)[entries] - lab, axis=1).mean()
    grid = np.round(srgb * 3) / 3
    grid_error = np.linalg.norm(oklab_from_linear(srgb_to_linear(grid)) - lab, axis=1).mean()
    assert error < 0.04 and error < grid_error, (error, grid_error)
    assert len(palette) == PALETTE_SIZE and set(entries) == set(range(PALETTE_SIZE))
    again, entries_again = colour_palette(srgb)
    np.testing.assert_array_equal(again, palette)
    np.testing.assert_array_equal(entries_again, entries)


def test_few_colours_get_one_exact_entry_each():
    colours = np.array([RED, BLUE, (0.9, 0.5, 0.1)])[np.arange(300) % 3]
    palette, entries = colour_palette(colours)
    assert len(palette) == 3
    np.testing.assert_allclose(palette[entries], srgb_to_linear(colours), atol=1e-6)


def test_a_reimport_recolours_its_palette_materials_and_another_file_gets_its_own(tmp_path):
    imp.import_gaussians(two_gaussians(tmp_path / "two.ply"))
    first = {mat.name: mat.as_pointer() for mat in bpy.data.materials}
    assert len(first) == 2
    gaussians_file(tmp_path / "two.ply", [[-0.5, 0, 0], [0.5, 0, 0]], [BLUE, (0.0, 1.0, 0.0)])
    ob = imp.import_gaussians(tmp_path / "two.ply").object
    assert {mat.name: mat.as_pointer() for mat in bpy.data.materials} == first
    colours = sorted(tuple(np.round(mat.diffuse_color[:3], 6)) for mat in bpy.data.materials)
    assert colours == [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0)]
    imp.import_gaussians(two_gaussians(tmp_path / "other.ply"))
    assert len(bpy.data.materials) == 4 and ob.name in bpy.data.objects


@pytest.mark.parametrize("display", ["ELLIPSOIDS", "POINTS"])
def test_cycles_renders_each_gaussians_colour(tmp_path, display):
    imp.import_gaussians(two_gaussians(tmp_path / "two.ply"), imp.ImportOptions(display=display))
    standard_view()
    px = render_pixels(tmp_path, "CYCLES")
    np.testing.assert_allclose(px[16, 16, :3], RED, atol=0.05)           # left: the red Gaussian
    np.testing.assert_allclose(px[16, 48, :3], BLUE, atol=0.05)          # right: the blue one


@pytest.mark.slow
def test_eevee_renders_each_gaussians_colour(tmp_path):
    """EEVEE (Material Preview's engine) draws the colours too (slow here: software GL compiles its shaders)."""
    imp.import_gaussians(two_gaussians(tmp_path / "two.ply"))
    standard_view()
    ids = bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
    px = render_pixels(tmp_path, next(e for e in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE") if e in ids))
    np.testing.assert_allclose(px[16, 16, :3], RED, atol=0.05)
    np.testing.assert_allclose(px[16, 48, :3], BLUE, atol=0.05)
