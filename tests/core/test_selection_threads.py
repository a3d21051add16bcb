"""The selection's threads: frames decoded ahead on a thread of their own (``frames.read_ahead``) come in order, with
the producer's errors, and stop when the caller stops; features found on two threads at once are those found one
frame at a time (real dark CCTV frames, CLAHE first); features and pairs started during the decode on the frames
likely to be candidates change no measurement, whether those frames turn out to be candidates or not."""
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.io.frames import open_source, read_ahead
from cipher.cipher_addon.core.selection import pairs

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"


def test_read_ahead_yields_every_item_in_order():
    assert list(read_ahead((k for k in range(100)), 3)) == list(range(100))
    assert list(read_ahead((k for k in []), 3)) == []


def test_read_ahead_raises_the_producers_error_after_its_items():
    def failing():
        yield 1
        yield 2
        raise InputError("broken frame")

    got = []
    with pytest.raises(InputError, match="broken frame"):
        for item in read_ahead(failing(), 2):
            got.append(item)
    assert got == [1, 2]


def test_closing_read_ahead_early_stops_and_closes_the_producer():
    produced, closed_on = [], []

    def endless():
        try:
            k = 0
            while True:
                produced.append(k)
                yield k
                k += 1
        finally:
            closed_on.append(threading.current_thread().name)

    items = read_ahead(endless(), 4)
    assert [next(items) for _ in range(5)] == [0, 1, 2, 3, 4]
    items.close()
    assert closed_on == ["cipher-read-ahead"]          # closed on its own thread, and only once
    assert len(produced) <= 5 + 4 + 2                  # it stopped at most a queue's depth (and one item) ahead
    assert not any(t.name == "cipher-read-ahead" for t in threading.enumerate())


def test_a_video_read_ahead_gives_the_frames_of_a_plain_decode(tmp_path):
    import cv2

    rng = np.random.default_rng(1)
    frames = [cv2.GaussianBlur(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), (5, 5), 0) for _ in range(12)]
    writer = cv2.VideoWriter(str(tmp_path / "v.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for bgr in frames:
        writer.write(bgr)
    writer.release()
    cap, plain = cv2.VideoCapture(str(tmp_path / "v.avi")), []
    while (frame := cap.read())[0]:
        plain.append(cv2.cvtColor(frame[1], cv2.COLOR_BGR2GRAY))
    got = list(open_source(tmp_path / "v.avi").frames(grey=True))
    assert [i for i, _ in got] == list(range(12)) and len(plain) == 12
    assert all(np.array_equal(a, b) for (_, a), b in zip(got, plain))
    assert set(open_source(tmp_path / "v.avi").read([3, 5])) == {3, 5}


def test_features_found_on_two_threads_are_those_found_one_at_a_time():
    """The real pan's dark frames, each CLAHE-normalised and its ORB features found on a pool of two threads, as
    the selection does: the same images, points and descriptors as with one thread (a CLAHE object shared by two
    threads mixed their images, and 17 of the bench video's 455 pairs measured differently)."""
    clip = REAL / "sewer_cctv_pan"
    if not clip.is_dir():
        pytest.fail(f"the real clip {clip} is missing (../shared/data/real/)")
    cfg = pairs.SelectionConfig()
    source = open_source(clip)
    raw, _, _ = pairs._decode(source, source.frames(grey=True), cfg, None)
    indices = sorted(raw) * 4                                       # every frame four times: threads collide more

    def found(workers):
        with ThreadPoolExecutor(workers) as pool:
            finder = pairs._Pairs(cfg, None, pool, None)
            return [f.result() for f in [pool.submit(finder._find, i, raw[i], None) for i in indices]]

    one, two = found(1), found(2)
    for a, b in zip(one, two):
        assert a.index == b.index
        assert np.array_equal(a.grey, b.grey)
        assert np.array_equal(a.points, b.points) and np.array_equal(a.descriptors, b.descriptors)


def _two_layer_frames(folder: Path, n: int = 40, black: int | None = None) -> None:
    """``n`` 160x120 PNG frames of two textured layers sliding sideways, the near band (rows 40-80) twice as fast
    as the far one; frame ``black`` all black."""
    import cv2

    rng = np.random.default_rng(3)
    far = cv2.GaussianBlur(rng.integers(0, 256, (120, 160 + 3 * n), dtype=np.uint8), (3, 3), 0)
    near = cv2.GaussianBlur(rng.integers(0, 256, (40, 160 + 6 * n), dtype=np.uint8), (3, 3), 0)
    folder.mkdir()
    for k in range(n):
        frame = far[:, 3 * k:3 * k + 160].copy()
        frame[40:80] = near[:, 6 * k:6 * k + 160]
        cv2.imwrite(str(folder / f"f{k:03d}.png"), frame * (k != black))


@pytest.mark.parametrize("black", [None, 13])
def test_the_work_started_during_the_decode_changes_nothing(tmp_path, monkeypatch, black):
    """Features and pairs started during the decode, on the frames the stated frame count makes likely candidates:
    every candidate's measurements and the outcome the same when the count is right, unknown (nothing started
    ahead) or wrong (other frames started ahead), with and without a frame skipped on the way (the candidates
    shift)."""
    import dataclasses

    _two_layer_frames(tmp_path / "frames", black=black)
    source = open_source(tmp_path / "frames")
    cfg = pairs.SelectionConfig(max_candidates=10, window=4)    # every 4th usable frame a candidate, 4 pairs each
    runs, found = [], pairs._Pairs.candidates

    def recorded(self, *args):
        ahead = (len(self.ahead_frames), len(self.measured))         # features and first frames' pairs started
        cands = found(self, *args)
        runs.append((ahead, [c.to_dict() for c in cands]))
        return cands

    monkeypatch.setattr(pairs._Pairs, "candidates", recorded)

    def selected(count):
        try:
            outcome = pairs.select_pair(dataclasses.replace(source, count=count), cfg).to_json()
        except pairs.SelectionRefused as e:
            outcome = str(e)
        ahead, cands = runs[-1]
        return outcome, cands, ahead

    right, cands, ahead = selected(source.count)
    assert len(cands) > 20 and ahead == (10, 6)             # 10 frames' features and 6 first frames' pairs ahead
    assert selected(None) == (right, cands, (0, 0))                 # nothing started ahead
    for count in (2 * source.count, source.count // 3):                 # other frames started ahead
        outcome, cands_then, ahead = selected(count)
        assert (outcome, cands_then) == (right, cands) and ahead[0] > 0
