"""A selection tuned once with `cipher select` is reproduced exactly by `cipher run --config` and by the add-on's
Settings File."""
import json
import subprocess
import sys
from pathlib import Path

import bpy
import pytest

from dataset_helpers import pair_scene

CIPHER = str(Path(sys.executable).with_name("cipher"))
TUNED = ["--features", "sift", "--t-baseline", "0.03", "--window", "6"]
"""Settings that choose another pair than the defaults on the dataset below."""


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return pair_scene(tmp_path_factory.mktemp("tuned")) / "images"


def _select(frames: Path, out: Path, *flags: str) -> dict:
    subprocess.run([CIPHER, "select", str(frames), "--json", str(out), "--quiet", *flags], check=True,
                   capture_output=True)
    return json.loads(out.read_text())


def test_a_tuned_selection_is_reproduced_by_cipher_run_and_in_blender(frames, tmp_path):
    default = _select(frames, tmp_path / "default.json")
    tuned = _select(frames, tmp_path / "tuned.json", *TUNED)
    assert tuned["pair"] != default["pair"]                           # the tuning matters here
    assert tuned["selection"]["features"] == "sift" and tuned["selection"]["window"] == 6

    done = subprocess.run([CIPHER, "run", str(frames), "--out", str(tmp_path / "run"), "--config",
                           str(tmp_path / "tuned.json"), "--refine-steps", "0", "--no-semantics", "--quiet"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    run = json.loads((tmp_path / "run" / "selection.json").read_text())
    assert run["pair"] == tuned["pair"] and run["selection"] == tuned["selection"]
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["selection"] == tuned["selection"] and config["reconstruction"]["refine_steps"] == 0

    s = bpy.context.scene.cipher
    s.input_path, s.selection_method = str(frames), "random"           # the file's method wins over the panel's
    s.config_path = str(tmp_path / "run" / "config.json")
    assert bpy.ops.cipher.select_pair() == {"FINISHED"}
    assert [s.frame_a, s.frame_b] == tuned["pair"]
    s.config_path = ""                                                 # without it the panel's settings count
    s.selection_method = "cipher"
    assert bpy.ops.cipher.select_pair() == {"FINISHED"}
    assert [s.frame_a, s.frame_b] == default["pair"]


def test_a_bad_settings_file_is_one_clean_error(frames, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"selection": {"windw": 6}}))
    s = bpy.context.scene.cipher
    s.input_path, s.config_path = str(frames), str(bad)
    with pytest.raises(RuntimeError) as err:
        bpy.ops.cipher.select_pair()
    assert "unknown setting windw" in str(err.value) and "Traceback" not in str(err.value)
