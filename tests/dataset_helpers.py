"""Reading a generated dataset back, independently of the generator's own writer."""
import json
from pathlib import Path

import cv2
import numpy as np

from cipher.cipher_addon.core.base.conventions import intrinsics, unproject
from cipher.synth.config import SceneConfig
from cipher.synth.geometry import Culvert


def load(path: Path):
    """-> (transforms dict, scene dict, culvert rebuilt from scene.json, K)."""
    tf = json.loads((path / "transforms.json").read_text())
    scene = json.loads((path / "scene.json").read_text())
    K = intrinsics(tf["fl_x"], tf["fl_y"], tf["cx"], tf["cy"])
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
