"""Bad parameters, refusal to overwrite, resume after a killed run, determinism, the script entry point."""
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import Cancelled, ConfigError, OutputExistsError
from cipher.synth.config import SceneConfig, resolve, with_overrides
from cipher.synth.dataset import generate, plan

ROOT = Path(__file__).resolve().parents[2]
CIPHER = [str(Path(sys.executable).parent / "cipher"), "synth"]
TINY = dict(engine="workbench", frames=4, resolution="96x54", seed=3)
TINY_FLAGS = ["--engine", "workbench", "--frames", "4", "--resolution", "96x54", "--seed", "3", "--quiet"]


def run_cli(*args, cmd=CIPHER, env=None):
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=300,
                          env=None if env is None else {**os.environ, **env})


def digest(folder: Path) -> dict:
    """sha256 of every file of a dataset (relative path -> hex), the hidden marker and the video included."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("flags, named", [
    (["--diameter", "-1"], "culvert.diameter"),
    (["--resolution", "100x300"], "camera.resolution"),
    (["--frames", "0"], "camera.frames"),
    (["--lamp-offset", "1,2"], "lighting.lamp_offset"),
    (["--frames", "2000", "--speed", "2"], "camera path"),
    (["--shape", "box", "--width", "1", "--height", "1", "--haunch", "0.6"], "culvert.haunch"),
    (["--scenes", "2", "--shard", "2/2"], "--shard"),
])
def test_bad_parameters_fail_before_rendering_with_a_named_message(tmp_path, flags, named):
    out = tmp_path / "ds"
    result = run_cli("--out", str(out), *TINY_FLAGS, *flags)
    assert result.returncode == 2
    assert named in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()


def test_unknown_config_keys_are_refused(tmp_path):
    bad = tmp_path / "config.json"
    bad.write_text(json.dumps({"culvert": {"diamter": 1.0}}))
    result = run_cli("--out", str(tmp_path / "ds"), "--config", str(bad), *TINY_FLAGS)
    assert result.returncode == 2 and "culvert.diamter" in result.stderr


def test_existing_datasets_are_not_overwritten(tmp_path):
    out = tmp_path / "ds"
    generate(with_overrides(SceneConfig(), TINY), out)
    before = digest(out)
    with pytest.raises(OutputExistsError):
        generate(with_overrides(SceneConfig(), {**TINY, "seed": 4}), out)
    assert digest(out) == before
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    result = run_cli("--out", str(other), *TINY_FLAGS)
    assert result.returncode == 2 and "is not a dataset" in result.stderr and "--overwrite" not in result.stderr
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    generate(with_overrides(SceneConfig(), {**TINY, "seed": 4}), out, overwrite=True)
    assert json.loads((out / "scene.json").read_text())["seed"] == 4


KILLED_RUN = """
import sys
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

def report(stage, done, total):
    print(stage, done, flush=True)
    if (stage, done) == ("rendering", {frame}):
        sys.stdin.read()  # wait here for the SIGKILL, so that it lands at this frame however fast the machine is

generate(with_overrides(SceneConfig(), {config}), sys.argv[1], progress=report)
"""
"""A run of ``generate`` that prints each progress report and, at one frame, waits to be killed."""


def test_a_killed_run_resumes_to_the_same_dataset(tmp_path):
    """A run killed (SIGKILL) when it reports frame 4 of 8 resumes from its finished frames to the very dataset of
    an uninterrupted run. The kill waits for the run's own progress report, never for a time; it may cut the
    writes of frame 3, which the second thread is finishing then, and the resume must cope with that too."""
    reference = tmp_path / "reference"
    assert run_cli("--out", str(reference), *TINY_FLAGS, "--frames", "8").returncode == 0
    out, frame, log = tmp_path / "killed", 4, tmp_path / "killed.log"
    code = KILLED_RUN.format(frame=frame, config={**TINY, "frames": 8})
    with log.open("w") as err, subprocess.Popen([sys.executable, "-c", code, str(out)], stdin=subprocess.PIPE,
                                                stdout=subprocess.PIPE, stderr=err, text=True,
                                                start_new_session=True) as proc:
        reports = []
        for line in proc.stdout:
            reports.append(line.split())
            if reports[-1] == ["rendering", str(frame)]:
                break
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert reports and reports[-1] == ["rendering", str(frame)], (reports, log.read_text()[-2000:])
    # When frame 4 is reported, frames 0-2 are written and frame 3 is being finished (its image comes last).
    done = len(list((out / "images").glob("*.png")))
    assert frame - 1 <= done <= frame and not (out / "transforms.json").exists()
    assert run_cli("--out", str(out), *TINY_FLAGS, "--frames", "8").returncode == 0
    assert digest(out) == digest(reference)
    # A finished dataset asked for again is left as it is.
    assert run_cli("--out", str(out), *TINY_FLAGS, "--frames", "8").returncode == 0
    assert digest(out) == digest(reference)


def test_cancelling_keeps_finished_frames(tmp_path):
    calls = []

    def stop_after_two(stage, done, total):
        calls.append(stage)
        return not (stage == "rendering" and done == 2)

    with pytest.raises(Cancelled):
        generate(with_overrides(SceneConfig(), TINY), tmp_path, progress=stop_after_two)
    assert len(list((tmp_path / "images").glob("*.png"))) == 2
    assert not list(tmp_path.rglob("*.tmp"))


def test_a_write_error_stops_the_run_and_keeps_the_finished_frames(tmp_path):
    """An error while a frame is finished on the second thread reaches the caller; the frames before it are
    complete, and no temporary file is left behind."""
    def block_frame_two(stage, done, total):
        if stage == "rendering" and done == 1:
            (tmp_path / "images" / "frame_00002.png").mkdir(parents=True)  # its image cannot be renamed there

    with pytest.raises(IsADirectoryError, match="frame_00002"):
        generate(with_overrides(SceneConfig(), TINY), tmp_path, progress=block_frame_two)
    assert sorted(p.name for p in (tmp_path / "images").glob("*.png")) == \
        ["frame_00000.png", "frame_00001.png", "frame_00002.png"]  # two images and the blocking folder
    assert (tmp_path / "depth" / "frame_00001.npy").is_file() and not list(tmp_path.rglob("*.tmp"))


def test_an_unwritable_output_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    result = run_cli("--out", str(blocker / "ds"), *TINY_FLAGS)
    assert result.returncode == 1 and "a_file" in result.stderr and "Traceback" not in result.stderr


def test_the_same_seed_gives_the_same_scene_and_another_seed_another():
    a = plan(with_overrides(SceneConfig(), {"seed": 21}))
    b = plan(with_overrides(SceneConfig(), {"seed": 21}))
    c = plan(with_overrides(SceneConfig(), {"seed": 22}))
    assert a[0].to_dict() == b[0].to_dict() and np.array_equal(a[3], b[3])
    assert a[0].to_dict() != c[0].to_dict() and not np.allclose(a[3], c[3])


def test_setting_one_parameter_leaves_the_other_draws_alone():
    free = resolve(with_overrides(SceneConfig(), {"seed": 8}))
    fixed = resolve(with_overrides(SceneConfig(), {"seed": 8, "diameter": 2.9}))
    assert fixed.culvert.diameter == 2.9
    assert (free.culvert.material, free.culvert.invert, free.camera.pitch_deg) == \
           (fixed.culvert.material, fixed.culvert.invert, fixed.camera.pitch_deg)


def test_scene_json_config_regenerates_the_same_plan(tmp_path):
    resolved, _, _, poses = plan(with_overrides(SceneConfig(), {"seed": 5, "shape": "box"}))
    again = plan(SceneConfig.from_dict(json.loads(json.dumps(resolved.to_dict()))))
    assert np.array_equal(poses, again[3]) and again[0].to_dict() == resolved.to_dict()


def test_shards_split_the_scenes(tmp_path):
    """Share 0/2 by hand, share 1/2 as a SLURM array's second task would get it (--shard auto)."""
    assert run_cli("--out", str(tmp_path), *TINY_FLAGS, "--frames", "2", "--scenes", "3",
                   "--shard", "0/2").returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene_0000", "scene_0002"]
    slurm = {"SLURM_ARRAY_TASK_ID": "1", "SLURM_ARRAY_TASK_COUNT": "2"}
    assert run_cli("--out", str(tmp_path), *TINY_FLAGS, "--frames", "2", "--scenes", "3", "--shard", "auto",
                   env=slurm).returncode == 0
    seeds = [json.loads((tmp_path / f"scene_{k:04d}" / "scene.json").read_text())["seed"] for k in range(3)]
    assert seeds == [3, 4, 5]


def test_the_script_entry_point_runs_as_blender_would_call_it(tmp_path):
    # `blender -b --python synth/cli.py -- ARGS` executes the file as a script with the args after `--`.
    out = tmp_path / "ds"
    result = run_cli("--", "--out", str(out), *TINY_FLAGS, "--frames", "2",
                     cmd=[sys.executable, str(ROOT / "synth" / "cli.py")])
    assert result.returncode == 0, result.stderr
    assert len(json.loads((out / "transforms.json").read_text())["frames"]) == 2


def test_invalid_values_raise_config_errors_in_the_api():
    with pytest.raises(ConfigError, match="camera.fps"):
        resolve(with_overrides(SceneConfig(), {"fps": -1.0}))
    with pytest.raises(ConfigError, match="shape"):
        resolve(with_overrides(SceneConfig(), {"shape": "oval"}))


@pytest.mark.parametrize("command", [["synth"], ["select"], ["demo"], []])
def test_every_command_prints_its_help(command):
    result = subprocess.run([str(Path(sys.executable).parent / "cipher"), *command, "--help"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0 and "usage: cipher" in result.stdout, result.stderr
