"""A pair the informative selection returns is reconstructed, or the next-best are tried, or the run refuses:
never a chosen pair that then fails."""
import json
import shutil

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.run.config import RunConfig
from cipher.cipher_addon.core.run.job import run
from cipher.cipher_addon.core.selection.pairs import SelectionConfig, SelectionRefused, select_pair
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig

from dataset_helpers import pair_scene


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return pair_scene(tmp_path_factory.mktemp("attempts")) / "images"


def _quick(**run) -> RunConfig:
    return RunConfig(reconstruction=ReconstructConfig(refine_steps=0), semantics=False, **run)


def test_a_pair_that_does_not_reconstruct_gives_way_to_the_next_best(frames, tmp_path):
    folder = tmp_path / "images"
    shutil.copytree(frames, folder)
    selection = select_pair(open_source(folder))
    ranked = [(c.a, c.b) for c in selection.ranked(8)]
    assert ranked[0] == selection.pair and len(ranked) >= 4
    # After the selection, frame A of its choice turns black (a dropout): that pair cannot be reconstructed.
    # The selection itself would skip a black frame, so the run is given the selection made before.
    a = selection.pair[0]
    names = sorted(folder.iterdir())
    cv2.imwrite(str(names[a]), np.zeros((180, 320, 3), np.uint8))
    from cipher.cipher_addon.core.run import job

    chosen, result = job._first_reconstructed(selection, open_source(folder), None, tmp_path / "run",
                                              _quick(attempts=8), None)
    failed = [tuple(t["pair"]) for t in chosen.tried]
    assert failed and all(a in p for p in failed) and failed == ranked[:len(failed)]
    assert chosen.pair == ranked[len(failed)] and a not in chosen.pair
    assert all("feature matches" in t["reason"] for t in chosen.tried)
    assert len(result[3].gaussians) > 1000
    written = sorted(p.name for p in (tmp_path / "run" / "frames").iterdir())
    assert written == [f"frame_{t}_{i:05d}.png" for t, i in zip("ab", chosen.pair)]   # the failed ones' are gone


def test_when_no_pair_reconstructs_the_run_refuses_and_chooses_none(frames, tmp_path):
    cfg = _quick(attempts=2)
    cfg.reconstruction.min_inliers = 100_000                            # no pair has that many matches
    with pytest.raises(SelectionRefused, match="no pair that passed could be reconstructed: frames"):
        run(frames, tmp_path / "run", cfg)
    saved = json.loads((tmp_path / "run" / "selection.json").read_text())
    assert saved["pair"] is None and len(saved["tried"]) == 2 and "refused" in saved
    assert not (tmp_path / "run" / "reconstruction").exists()
    # A baseline's pair is its definition: it is tried alone, and its failure is the reconstruction's.
    cfg.selection = SelectionConfig(method="first-last")
    with pytest.raises(Exception, match="feature matches") as err:
        run(frames, tmp_path / "baseline", cfg)
    assert not isinstance(err.value, SelectionRefused)
    assert json.loads((tmp_path / "baseline" / "selection.json").read_text())["pair"] == [0, 16]
