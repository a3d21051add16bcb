"""The inspection path (a CCTV crawler's run): its poses against the events recorded as truth, the planned run's
limits (speeds, stops, head turns), smoothness, determinism, the frame cap, validation and scene.json."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.conventions import project
from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.synth.config import SceneConfig, resolve, with_overrides
from cipher.synth.dataset import generate, plan
from cipher.synth.trajectory import EVENT_KINDS, HEAD_RAMP_S, MIN_RAMP_S, plan_run

AT_REST = ("stop", "turn_toward", "look", "turn_back")
MOVING = ("drive", "reverse", "jolt")
STILL = dict(jitter_m=0.0, jitter_deg=0.0)
SCENES = {
    # Round concrete pipe on sediment (jolts), sampled finely, without vehicle shake: the planned motion itself.
    "sediment": dict(seed=1, shape="circular", material="concrete", invert="sediment", debris=2, fps=30.0, **STILL),
    # A box culvert in steel with the default shake, at the default 10 fps.
    "box": dict(seed=4, shape="box", material="steel", invert="none", fps=10.0),
    # A short pipe where it stops at every joint and reverses after every stop.
    "reversing": dict(seed=7, length=12.0, joint_stops=1.0, reverses=1.0, fps=25.0, invert="water", **STILL),
}


class Planned:
    """A planned inspection run: resolved config, culvert, K (3, 3), poses (N, 4, 4) c2w_gl, scene.json's events,
    and the camera's centre (N, 3), view yaw and pitch (N,) degrees, as measured from the poses."""

    def __init__(self, overrides: dict):
        self.config, self.culvert, self.K, self.poses = plan(with_overrides(SceneConfig(),
                                                                            dict(trajectory="inspection", **overrides)))
        self.cam = self.config.camera
        self.events = plan_run(self.config, self.culvert).records(self.cam.fps, self.cam.frames)
        self.centre = self.poses[:, :3, 3]
        forward = -self.poses[:, :3, 2]
        self.yaw = np.degrees(np.arctan2(forward[:, 0], forward[:, 1]))
        self.pitch = np.degrees(np.arcsin(np.clip(forward[:, 2], -1, 1)))

    def of(self, *kinds) -> list[dict]:
        return [e for e in self.events if e["kind"] in kinds]

    def frames_of(self, *kinds) -> np.ndarray:
        """(N,) bool: the frames inside events of these kinds."""
        m = np.zeros(len(self.poses), bool)
        for e in self.of(*kinds):
            m[e["start_frame"]:e["end_frame"]] = True
        return m

    def moves(self) -> list[tuple[int, int]]:
        """[first, end) frames of each rest-to-rest move (drive or reverse, with the jolts on the way)."""
        out, start = [], None
        for e in self.events:
            if e["kind"] in MOVING and start is None:
                start = e["start_frame"]
            if e["kind"] in AT_REST and start is not None:
                out.append((start, e["start_frame"]))
                start = None
        return out + ([(start, len(self.poses))] if start is not None else [])


@pytest.fixture(scope="module", params=list(SCENES))
def run(request) -> Planned:
    return Planned(SCENES[request.param])


@pytest.fixture(scope="module")
def still() -> Planned:
    return Planned(SCENES["sediment"])


def test_the_events_tile_the_run_without_gaps_or_overlaps(run):
    ev = run.events
    assert len(run.poses) == run.cam.frames and ev[0]["start_frame"] == 0 and ev[-1]["end_frame"] == run.cam.frames
    assert all(a["end_frame"] == b["start_frame"] and a["end_s"] == b["start_s"] for a, b in zip(ev, ev[1:]))
    assert all(e["end_frame"] > e["start_frame"] and e["end_s"] > e["start_s"] for e in ev)
    assert {e["kind"] for e in ev} <= set(EVENT_KINDS)
    # The frame ranges are the frames whose time lies in the event.
    for e in ev:
        t = np.arange(e["start_frame"], e["end_frame"]) / run.cam.fps
        assert t[0] >= e["start_s"] - 1e-4 and t[-1] < e["end_s"] + 1e-4
    # A crawler's run: 30 s to several minutes, stopping, turning and driving.
    assert 30 <= ev[-1]["end_s"] <= 600 and {"drive", "stop", "turn_toward", "look", "turn_back"} <= {
        e["kind"] for e in ev}


def test_the_camera_does_not_move_while_the_crawler_stands(run):
    rest = run.of(*AT_REST)
    assert len(rest) >= 5
    for e in rest:
        c = run.centre[e["start_frame"]:e["end_frame"]]
        assert np.abs(c - c[0]).max() < 1e-9, e
        assert c[0, 1] == pytest.approx(e["y_m"][0], abs=1e-5) and e["y_m"][0] == e["y_m"][1]
    # Stops are where they say: before the joints and defects they name.
    for e in run.of("stop"):
        for y in e["joints_y_m"]:
            assert 0 < y - e["y_m"][0] < 2.0
        defects = {d.instance: d for d in run.culvert.defects}
        for instance in e["instances"]:
            assert defects[instance].y > e["y_m"][0]


def test_stops_last_one_to_ten_seconds_with_their_turns(run):
    # A stop, as the crawler sees it: the whole time at rest between two moves (or the run's end).
    stops, current = [], None
    for e in run.events:
        if e["kind"] in AT_REST:
            current = current or []
            current.append(e)
        elif current:
            stops.append(current)
            current = None
    assert len(stops) >= 3
    for stop in stops:
        span = stop[-1]["end_s"] - stop[0]["start_s"]
        turns = [e for e in stop if e["kind"] == "turn_toward"]
        assert span >= 1.0 - 1e-3, stop
        if len(turns) <= 1:
            assert span <= 10.0 + 1e-3, stop
        else:  # at several defects at once it stops as long as its turns need, with no pause beyond 10 s
            assert sum(e["end_s"] - e["start_s"] for e in stop if e["kind"] == "stop") <= 10.0 + 1e-3


def test_speeds_stay_between_the_slowest_and_fastest_cruise(run):
    y = run.centre[:, 1]
    v = np.gradient(y) * run.cam.fps
    moving = run.frames_of(*MOVING)
    shake = 2 * np.pi * 3.0 * run.cam.jitter_m               # the shake's fastest speed (3 Hz at full amplitude)
    assert np.abs(v).max() <= run.cam.speed + shake + 1e-6
    if run.cam.jitter_m == 0:
        # Cruising (no acceleration): between min_speed and speed.
        a = np.gradient(v) * run.cam.fps
        cruising = moving & (np.abs(a) < 1e-6) & (np.abs(v) > 1e-3)
        assert cruising.sum() > 0.1 * moving.sum()
        assert np.all((np.abs(v[cruising]) >= run.cam.min_speed - 1e-6) & (np.abs(v[cruising]) <= run.cam.speed))
        for e in run.of("drive"):
            assert v[e["start_frame"]:e["end_frame"]].min() > -1e-9
        for e in run.of("reverse"):
            assert v[e["start_frame"]:e["end_frame"]].max() < 1e-9
    for start, end in run.moves():
        assert np.abs(v[start:end]).max() >= run.cam.min_speed - 1e-3
    for e in run.of("drive", "reverse"):
        assert all(run.cam.min_speed <= abs(s) <= run.cam.speed for s in e["cruise_m_s"]), e


def test_the_planned_motion_is_smooth_except_at_jolts(still):
    r, fps = still, still.cam.fps
    y, z = r.centre[:, 1], r.centre[:, 2]
    # Along the axis: acceleration within 1.5 accel, jerk within 6 accel / MIN_RAMP_S (finite differences of a C2
    # path are averages of these derivatives, so the bounds hold for them too).
    assert np.abs(np.diff(y, 2)).max() * fps ** 2 <= 1.5 * r.cam.accel * (1 + 1e-3)
    assert np.abs(np.diff(y, 3)).max() * fps ** 3 <= 6 * r.cam.accel / MIN_RAMP_S * (1 + 1e-3)
    # Height and view: fixed but for the jolts, whose bumps stay within their size.
    jolt = r.frames_of("jolt")
    assert jolt.sum() > 0
    assert np.abs(z[~jolt] - r.cam.camera_height).max() < 1e-12
    assert np.abs(z[jolt] - r.cam.camera_height).max() <= r.cam.jolt_m + 1e-9
    near_jolt = np.convolve(jolt, np.ones(7), "same") > 0
    for angle in (r.yaw, r.pitch):
        acc = np.abs(np.diff(angle, 2)) * fps ** 2
        jerk = np.abs(np.diff(angle, 3)) * fps ** 3
        assert acc[~near_jolt[1:-1]].max() <= 1.5 * r.cam.turn_rate_max / HEAD_RAMP_S * 1.01
        assert jerk[~near_jolt[1:-2]].max() <= 6 * r.cam.turn_rate_max / HEAD_RAMP_S ** 2 * 1.01
    # Jolts are small and fast: a bump of the view of at most jolt_deg.
    for e in r.of("jolt"):
        bump = r.pitch[e["start_frame"]:e["end_frame"]] - r.cam.pitch_deg
        assert 0 < np.abs(bump).max() <= e["pitch_deg"] + 1e-6 <= r.cam.jolt_deg + 1e-6
        assert e["end_s"] - e["start_s"] <= 1.0


def test_jolts_happen_over_debris_and_sediment(still):
    jolts = still.of("jolt")
    debris = {d.instance: d for d in still.culvert.of_kind("debris")}
    over = [e for e in jolts if e["cause"] == "debris"]
    assert {e["instance"] for e in over} == set(debris)
    for e in over:  # the crawler's camera passes over the rock during the jolt
        lo, hi = sorted(e["y_m"])
        assert lo - 0.2 <= debris[e["instance"]].y <= hi + 0.2
    assert any(e["cause"] == "sediment" for e in jolts)
    assert not [e for e in Planned(dict(SCENES["sediment"], invert="water", debris=0)).events if e["kind"] == "jolt"]


def test_the_head_turns_within_its_limits_and_rates(run):
    fps = run.cam.fps
    shake = 0.0 if run.cam.jitter_deg == 0 else 0.02   # degrees: the vehicle's shake in a frame next to a move
    turning = run.of("turn_toward", "turn_back")
    assert len(turning) >= 2
    for e in turning + run.of("look"):
        s = slice(e["start_frame"], e["end_frame"])
        assert np.abs(run.yaw[s]).max() <= run.cam.head_yaw_deg + 1e-6
        assert np.abs(run.pitch[s]).max() <= run.cam.head_pitch_deg + 1e-6
    for e in turning:
        assert run.cam.turn_rate_min - 1e-6 <= e["rate_deg_s"] <= run.cam.turn_rate_max + 1e-6
        s = slice(max(e["start_frame"] - 1, 0), e["end_frame"] + 1)
        rate = np.hypot(np.diff(run.yaw[s]), np.diff(run.pitch[s])) * fps
        assert rate.max() <= e["rate_deg_s"] * (1 + 1e-6) + 2 * shake * fps
        if fps >= 25:  # sampled finely enough to see the turn's top rate
            assert rate.max() >= 0.95 * e["rate_deg_s"]
        # It turns from where the head was to where the event says (each within a frame's turn of its end).
        step = e["rate_deg_s"] / fps + shake
        first, last = e["start_frame"], e["end_frame"] - 1
        assert np.hypot(run.yaw[first] - e["from_deg"][0], run.pitch[first] - e["from_deg"][1]) <= step
        assert np.hypot(run.yaw[last] - e["to_deg"][0], run.pitch[last] - e["to_deg"][1]) <= step
    # Between its turns the head holds on the defect, where they end and start.
    for k, e in enumerate(run.events):
        if e["kind"] == "look":
            s = slice(e["start_frame"], e["end_frame"])
            assert np.abs(run.yaw[s] - e["view_deg"][0]).max() < 1e-6 and \
                np.abs(run.pitch[s] - e["view_deg"][1]).max() < 1e-6
            assert run.events[k - 1]["to_deg"] == e["view_deg"] == run.events[k + 1]["from_deg"]


def test_a_turn_looks_at_its_defect(run):
    w, h = run.config.resolution_wh
    records = {d["instance"]: d for d in run.culvert.defect_records()}
    looks = run.of("look")
    assert len(looks) >= 2
    for e in looks:
        target = np.array([records[e["instance"]]["position"]])  # the defect's own record, not the event's copy
        assert e["target_m"] == pytest.approx(target[0].tolist(), abs=1e-6)
        for i in range(e["start_frame"], e["end_frame"]):
            uv, z = project(target, run.K, run.poses[i])
            assert z[0] > 0 and 0 <= uv[0, 0] < w and 0 <= uv[0, 1] < h
            if not e["clipped"]:  # aimed straight at it
                assert np.abs(uv[0] - run.K[:2, 2]).max() < 0.5
        # The head turned to it: at the turn's start the defect was elsewhere.
        turn = next(t for t in run.of("turn_toward") if t["end_frame"] == e["start_frame"])
        before, z = project(target, run.K, run.poses[turn["start_frame"]])
        assert z[0] <= 0 or np.linalg.norm(before[0] - run.K[:2, 2]) > 5


def test_a_narrow_head_is_cut_at_its_limits():
    r = Planned(dict(SCENES["box"], head_yaw_deg=8.0, head_pitch_deg=10.0))
    looks = r.of("look")
    assert any(e["clipped"] for e in looks)
    assert np.abs(r.yaw[r.frames_of(*AT_REST)]).max() <= 8.0 + 1e-6
    assert np.abs(r.pitch[r.frames_of(*AT_REST)]).max() <= 10.0 + 1e-6


def test_the_same_seed_gives_the_same_run_and_another_seed_another():
    a, b = Planned(SCENES["box"]), Planned(SCENES["box"])
    c = Planned(dict(SCENES["box"], seed=5))
    assert np.array_equal(a.poses, b.poses) and a.events == b.events
    assert a.events != c.events and (len(a.poses) != len(c.poses) or not np.allclose(a.poses, c.poses))


def test_the_run_draws_each_choice_from_its_own_stream():
    free = Planned(dict(SCENES["box"], reverses=0.5))
    calm = Planned(dict(SCENES["box"], reverses=0.0))
    assert free.of("reverse") and not calm.of("reverse")
    where = lambda r: [(e["at"], e["y_m"][0]) for e in r.of("stop") if e["at"] != ["reverse"]]
    assert where(free) == where(calm)
    turns = lambda r: [(e["instance"], e["to_deg"], e["rate_deg_s"]) for e in r.of("turn_toward")]
    assert turns(free) == turns(calm)


def test_frames_cap_the_run_at_its_start():
    whole = Planned(SCENES["box"])
    capped = Planned(dict(SCENES["box"], frames=600))
    assert len(capped.poses) == 600 and capped.events[-1]["end_frame"] == 600
    assert np.array_equal(capped.poses, whole.poses[:600])
    k = len(capped.events) - 1
    assert capped.events[:k] == whole.events[:k] and whole.events[k]["end_frame"] >= 600
    assert capped.events[k]["kind"] == whole.events[k]["kind"] and capped.events[k]["end_s"] <= 60.0 + 1e-6
    with pytest.raises(ConfigError, match=rf"camera.frames must be at most {whole.cam.frames}"):
        resolve(with_overrides(SceneConfig(), dict(SCENES["box"], trajectory="inspection",
                                                   frames=whole.cam.frames + 1)))


def test_scene_json_config_feeds_the_same_run_back():
    first = Planned(SCENES["reversing"])
    again = plan(SceneConfig.from_dict(json.loads(json.dumps(first.config.record()))))
    assert np.array_equal(again[3], first.poses)
    assert plan_run(again[0], again[1]).records(again[0].camera.fps, again[0].camera.frames) == first.events
    # The other paths' records leave the inspection parameters out.
    dolly = resolve(with_overrides(SceneConfig(), {"seed": 1})).record()
    assert "min_speed" not in dolly["camera"] and "min_speed" in first.config.record()["camera"]


@pytest.mark.parametrize("overrides, named", [
    ({"min_speed": 0.4}, "camera.min_speed"),
    ({"stop_min_s": 12.0}, "camera.stop_min_s"),
    ({"turn_rate_min": 40.0}, "camera.turn_rate_min"),
    ({"run_distance": 30.0}, "camera.run_distance"),
    ({"head_yaw_deg": 120.0}, "camera.head_yaw_deg"),
    ({"joint_stops": 1.5}, "camera.joint_stops"),
    ({"accel": 0.0}, "camera.accel"),
    ({"start": 23.2}, "camera.start"),
])
def test_bad_run_parameters_are_named(overrides, named):
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        resolve(with_overrides(SceneConfig(), dict(trajectory="inspection", **overrides)))


def test_the_run_parameters_are_listed_in_the_help():
    result = subprocess.run([str(Path(sys.executable).parent / "cipher"), "synth", "--help"], capture_output=True,
                            text=True, timeout=60)
    for flag in ("inspection", "--run-distance", "--min-speed", "--stop-max-s", "--turn-rate-max", "--reverses",
                 "--jolt-deg", "--sediment-jolts", "--head-pitch-deg"):
        assert flag in result.stdout


def test_a_rendered_run_records_its_events_and_sees_what_it_turns_to(tmp_path):
    """Rendered (fast mode, tiny) up to the end of its first look: scene.json holds the events, and the truth's
    instance image shows the defect the head turned to at the image centre."""
    overrides = dict(trajectory="inspection", seed=2, fps=4.0, length=10.0, resolution="64x36", engine="workbench",
                     degrade="clean")
    whole = Planned({k: v for k, v in overrides.items() if k != "trajectory"})
    first_look = whole.of("look")[0]
    frames = first_look["end_frame"]
    assert frames <= 200
    out = tmp_path / "ds"
    generate(with_overrides(SceneConfig(), dict(overrides, frames=frames)), out)
    scene = json.loads((out / "scene.json").read_text())
    transforms = json.loads((out / "transforms.json").read_text())
    assert len(transforms["frames"]) == frames and scene["events"][-1]["end_frame"] == frames
    assert scene["events"] == json.loads(json.dumps(whole.events[:len(scene["events"])]))
    assert scene["events"][-1]["kind"] == "look" and "events" in (out / "README.md").read_text()
    w, h = 64, 36
    for i in range(first_look["start_frame"], frames):
        instances = cv2.imread(str(out / transforms["frames"][i]["instance_path"]), cv2.IMREAD_UNCHANGED)
        assert first_look["instance"] in instances[h // 2 - 2:h // 2 + 2, w // 2 - 2:w // 2 + 2], i


@pytest.mark.slow
def test_a_600_frame_run_generates_in_the_fast_mode(tmp_path):
    out = tmp_path / "run"
    generate(with_overrides(SceneConfig(), dict(trajectory="inspection", seed=3, frames=600, resolution="256x144",
                                                engine="workbench")), out)
    transforms = json.loads((out / "transforms.json").read_text())
    scene = json.loads((out / "scene.json").read_text())
    assert len(transforms["frames"]) == 600 and len(list((out / "images").glob("*.png"))) == 600
    assert scene["events"][0]["start_frame"] == 0 and scene["events"][-1]["end_frame"] == 600
    assert {"drive", "stop"} <= {e["kind"] for e in scene["events"]}
