"""The selected frames' images live on in a saved .blend."""
import bpy
import numpy as np

from cipher.cipher_addon.blender import analysis


def test_the_frame_images_survive_saving_and_reopening(tmp_path):
    rgb = np.zeros((12, 20, 3), np.uint8)
    rgb[:6, :, 0] = 200                                              # the top half red
    analysis.load_frame_image("A", 7, rgb)
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    (image,) = analysis.frame_images().values()
    assert image.name == "CIPHER frame A (7)" and tuple(image.size) == (20, 12)
    pixels = np.array(image.pixels[:]).reshape(12, 20, 4)[::-1]      # Blender's rows run bottom to top
    assert pixels[0, 0, 0] > 0.7 and pixels[-1, 0, 0] < 0.1
