"""A stand-in for a user's own segmenter, for the README's `--segmenter "python my_model.py {image} {out}"`: the
shipped segmenter's class probabilities, (H, W, 9) float32, computed in the project's environment.
tests/test_readme.py copies it beside the README's commands (next to `.venv`); it needs nothing but the standard
library of whichever `python` runs it."""
import subprocess
import sys
from pathlib import Path

SEGMENT = """
import sys
import cv2
import numpy as np
from cipher.cipher_addon.core.semantics.segmenter import load_segmenter, segment
rgb = np.ascontiguousarray(cv2.imread(sys.argv[1])[..., ::-1])
np.save(sys.argv[2], segment(load_segmenter(), rgb)[0])
"""
python = Path(__file__).resolve().parent / ".venv" / "bin" / "python"
sys.exit(subprocess.run([str(python), "-c", SEGMENT, *sys.argv[1:]]).returncode)
