"""A stand-in for a user's own two-view model, for the README's `--backend "python my_lsm.py {image_a} {image_b}
{out}"`: it meets the backend contract with CIPHER's own method. tests/test_readme.py copies it beside the README's
commands (next to `.venv`); it needs nothing but the standard library of whichever `python` runs it."""
import subprocess
import sys
from pathlib import Path

image_a, image_b, out = sys.argv[1:]
cipher = Path(__file__).resolve().parent / ".venv" / "bin" / "cipher"
argv = [str(cipher), "reconstruct", image_a, image_b, "--out", out, "--refine-steps", "0", "--quiet"]
sys.exit(subprocess.run(argv).returncode)
