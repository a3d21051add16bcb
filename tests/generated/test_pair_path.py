"""The README's way from a selection to an evaluation: `cipher select --export`, `cipher reconstruct` of the exported
pair with the dataset's intrinsics, `cipher evaluate` of that folder against the dataset (issue 21)."""
import json
import subprocess

import cv2
import numpy as np

from core_helpers import CIPHER
from dataset_helpers import pair_scene


def cipher(*args: str) -> str:
    result = subprocess.run([CIPHER, *args], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def test_exported_pair_reconstructs_and_evaluates(tmp_path):
    dataset = pair_scene(tmp_path / "culvert")
    cipher("select", str(dataset), "--json", str(tmp_path / "sel.json"), "--export", str(tmp_path / "pair"),
           "--quiet")
    a, b = json.loads((tmp_path / "sel.json").read_text())["pair"]
    exported = sorted((tmp_path / "pair").glob("*.png"))
    assert [p.name for p in exported] == [f"frame_{a:05d}.png", f"frame_{b:05d}.png"]
    for path in exported:                               # the dataset's own frames, on its transforms.json camera
        assert np.array_equal(cv2.imread(str(path)), cv2.imread(str(dataset / "images" / path.name)))

    cipher("reconstruct", *map(str, exported), "--out", str(tmp_path / "rec"), "--transforms",
           str(dataset / "transforms.json"), "--refine-steps", "0", "--quiet")
    cipher("evaluate", "--dataset", str(dataset), "--recon", str(tmp_path / "rec"), "--json",
           str(tmp_path / "metrics.json"))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["frames"] == [a, b]
    assert metrics["rotation_error_deg"] < 1 and metrics["translation_error_deg"] < 5
