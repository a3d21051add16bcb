"""What the generator needs of a Blender build: the truth passes read without OpenImageIO (exactly as Blender
computed them), the denoiser and sampling pattern probed and recorded, a missing mode one clear error."""
import json
import os
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from cipher.synth import blender_scene
from cipher.synth.blender_scene import BlenderBuildError, CulvertScene, read_exr, rendering_record
from cipher.synth.cli import main as synth_main
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate, plan

TINY = dict(frames=2, resolution="96x54", seed=4, poles=1, debris=1, degrade="clean")


def openimageio():
    """The OpenImageIO module inside the bpy wheel (5.0 and 4.5 have one, 4.2 has none), or skip."""
    site = os.path.join(bpy.utils.resource_path("LOCAL"), "python", "lib",
                        f"python{sys.version_info.major}.{sys.version_info.minor}", "site-packages")
    if os.path.isdir(site) and site not in sys.path:
        sys.path.append(site)
    return pytest.importorskip("OpenImageIO", reason=f"bpy {bpy.app.version_string} has no OpenImageIO module")


def read_with_openimageio(oiio, path: Path) -> dict:
    """The reference reader (the generator's before it used OpenCV): every part and channel of an EXR ->
    {pass: (H, W, C) float32}, channels in RGBA / XYZ order."""
    inp = oiio.ImageInput.open(str(path))
    channels: dict[str, list] = {}
    part = 0
    while inp.seek_subimage(part, 0):
        pixels = inp.read_image(format="float")
        for k, name in enumerate(inp.spec().channelnames):
            pieces = name.split(".")
            channels.setdefault(pieces[-2] if len(pieces) > 1 else "Combined", []).append((pieces[-1], pixels[..., k]))
        part += 1
    inp.close()
    order = {c: k for k, c in enumerate("RGBAXYZV")}
    return {name: np.stack([a for _, a in sorted(chs, key=lambda c: order[c[0]])], -1)
            for name, chs in channels.items()}


@pytest.fixture
def scene(tmp_path):
    resolved, culvert, K, poses = plan(with_overrides(SceneConfig(), dict(TINY, engine="workbench")))
    scene = CulvertScene(resolved, culvert, K, tmp_path)
    scene.set_pose(poses[1])
    return scene


def test_truth_passes_are_the_multilayer_exr_of_the_same_render_bit_for_bit(scene, tmp_path):
    oiio = openimageio()
    passes = scene.render_truth()
    img = scene.truth.render.image_settings
    if hasattr(img, "media_type"):
        img.media_type = "MULTI_LAYER_IMAGE"
    img.file_format, img.color_depth = "OPEN_EXR_MULTILAYER", "32"
    scene.truth.render.filepath = str(tmp_path / "multilayer.exr")
    bpy.ops.render.render(write_still=True, scene=scene.truth.name)
    reference = read_with_openimageio(oiio, tmp_path / "multilayer.exr")
    assert passes["Combined"].dtype == passes["Depth"].dtype == np.float32
    np.testing.assert_array_equal(passes["Combined"], reference["Combined"])
    np.testing.assert_array_equal(passes["Depth"][..., 0], reference["Depth"][..., 0])
    surface = passes["Combined"][..., 3] > 0.5
    assert 0.5 < surface.mean() and np.all(passes["Depth"][surface, 0] < 100)  # metres, not a far plane


def test_half_float_pictures_read_as_openimageio_reads_them(scene, tmp_path):
    oiio = openimageio()
    path = tmp_path / "picture.exr"
    scene.scene.render.image_settings.color_depth = "16"
    scene.scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True, scene=scene.scene.name)
    picture = read_exr(path)
    np.testing.assert_array_equal(picture, read_with_openimageio(oiio, path)["Combined"])
    assert picture.shape == (54, 96, 4) and picture[..., :3].max() > 0.05


def test_the_rendering_record_names_what_this_build_renders_with():
    cycles = with_overrides(SceneConfig(), TINY)
    record = rendering_record(cycles)
    import _cycles

    assert record["denoiser"] == ("OPENIMAGEDENOISE" if _cycles.with_openimagedenoise else None)
    assert record["sampling_pattern"] == "BLUE_NOISE" and record["notes"] == []  # every bpy wheel has both
    assert rendering_record(with_overrides(cycles, {"denoise": False}))["denoiser"] is None
    assert rendering_record(with_overrides(cycles, {"engine": "workbench"})) == {"engine": "workbench", "notes": []}
    assert "CIPHER probe" not in bpy.data.scenes


def test_an_option_the_build_lacks_falls_through_to_the_next():
    cy = bpy.context.scene.cycles
    before = cy.denoiser
    assert blender_scene._first_offered(cy, "denoiser", ("NO_SUCH_DENOISER",)) is None and cy.denoiser == before
    assert blender_scene._first_offered(cy, "denoiser", ("NO_SUCH_DENOISER", "OPENIMAGEDENOISE")) \
        == cy.denoiser == "OPENIMAGEDENOISE"


def test_scene_json_records_the_rendering(tmp_path):
    generate(with_overrides(SceneConfig(), dict(TINY, engine="workbench")), tmp_path / "ds")
    scene_json = json.loads((tmp_path / "ds" / "scene.json").read_text())
    assert scene_json["rendering"] == {"engine": "workbench", "notes": []}


def test_a_build_without_cycles_is_one_clear_error_before_anything_is_written(tmp_path, capsys):
    """Cycles switched off (it is an add-on) is such a build; the fast mode still works there."""
    import addon_utils  # importable once bpy is

    addon_utils.disable("cycles", default_set=True)
    try:
        with pytest.raises(BlenderBuildError, match="no Cycles: render with --engine workbench"):
            generate(with_overrides(SceneConfig(), TINY), tmp_path / "api")
        assert not (tmp_path / "api").exists()
        assert synth_main(["--out", str(tmp_path / "cli"), "--frames", "2", "--resolution", "96x54"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("cipher synth: error: this Blender build has no Cycles") and err.count("\n") == 1
        assert not (tmp_path / "cli").exists()
        assert rendering_record(with_overrides(SceneConfig(), dict(TINY, engine="workbench")))["engine"] == \
            "workbench"
    finally:
        addon_utils.enable("cycles", default_set=True)


def test_an_unreadable_render_is_a_clear_error(tmp_path):
    with pytest.raises(BlenderBuildError, match="wrote no render"):
        read_exr(tmp_path / "missing.exr")
    (tmp_path / "broken.exr").write_bytes(b"not an EXR")
    with pytest.raises(BlenderBuildError, match="OpenCV .* cannot read the render"):
        read_exr(tmp_path / "broken.exr")
