"""Generated datasets for the tests, and reading them back independently of the generator's own writer."""
import json
from pathlib import Path

import cv2
import numpy as np

from cipher.cipher_addon.core.base.conventions import intrinsics, principal_point_from_file, unproject
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate
from cipher.synth.geometry import Culvert

PAIR_SCENE = dict(resolution="320x180", trajectory="dolly", frames=17, diameter=1.5, seed=4, degrade="clean",
                  engine="workbench")
"""A small culvert (Workbench, clean camera) whose frames 0 and 16, and its informative pair, reconstruct."""


def pair_scene(out: Path) -> Path:
    """Generate ``PAIR_SCENE`` into ``out`` -> ``out``."""
    generate(with_overrides(SceneConfig(), PAIR_SCENE), out)
    return out


def load(path: Path):
    """-> (transforms dict, scene dict, culvert rebuilt from scene.json, K)."""
    tf = json.loads((path / "transforms.json").read_text())
    scene = json.loads((path / "scene.json").read_text())
    K = intrinsics(tf["fl_x"], tf["fl_y"], *principal_point_from_file(tf["cx"], tf["cy"]))
    return tf, scene, Culvert(SceneConfig.from_dict(scene["config"])), K


def frame_truth(path: Path, frame: dict):
    depth = np.load(path / frame["depth_file_path"])
    labels = cv2.imread(str(path / frame["mask_path"]), cv2.IMREAD_UNCHANGED)
    instances = cv2.imread(str(path / frame["instance_path"]), cv2.IMREAD_UNCHANGED)
    return depth, labels, instances


def surface_points(path: Path, frame: dict, K):
    """World points (N, 3) of every valid depth pixel, with their (N,) labels, instances and (N, 2) pixels."""
    depth, labels, instances = frame_truth(path, frame)
    v, u = np.nonzero(depth > 0)
    uv = np.stack([u, v], 1).astype(float)
    pts = unproject(depth[v, u], K, np.array(frame["transform_matrix"]), uv)
    return pts, labels[v, u], instances[v, u], uv
