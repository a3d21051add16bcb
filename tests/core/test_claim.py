"""Claiming an output folder by fingerprint (core/base/claim.py): resume, refusals and their messages."""
import json

import pytest

from cipher.cipher_addon.core.base.claim import claim_folder, differences
from cipher.cipher_addon.core.base.errors import OutputExistsError

PRINT = {"format_version": 1, "config": {"frames": 12, "camera": {"fps": 10}}, "scenes": [1, 2]}
WORDS = dict(what="an experiment", remedy="use --elsewhere")


def test_a_new_folder_is_claimed_and_the_same_work_resumes(tmp_path):
    out = tmp_path / "new" / "run"
    assert claim_folder(out, "marker.json", PRINT, **WORDS) is False
    assert json.loads((out / "marker.json").read_text()) == PRINT
    (out / "result.txt").write_text("work")                  # its own outputs do not make it foreign
    assert claim_folder(out, "marker.json", PRINT, **WORDS) is True
    assert claim_folder(tmp_path / "empty", "marker.json", PRINT, **WORDS) is False


def test_other_settings_are_refused_naming_what_differs(tmp_path):
    claim_folder(tmp_path, "marker.json", PRINT, **WORDS)
    other = {**PRINT, "config": {"frames": 16, "camera": {"fps": 3}}}
    with pytest.raises(OutputExistsError, match=r"holds an experiment made with other settings "
                                                r"\(different: config\.camera\.fps, config\.frames\); use --elsewhere"):
        claim_folder(tmp_path, "marker.json", other, **WORDS)
    assert json.loads((tmp_path / "marker.json").read_text()) == PRINT  # the refused claim wrote nothing
    assert claim_folder(tmp_path, "marker.json", other, **WORDS, overwrite=True) is False
    assert json.loads((tmp_path / "marker.json").read_text()) == other


def test_differences_descend_into_dicts_and_compare_the_rest_whole():
    assert differences(PRINT, PRINT) == []
    assert differences(PRINT, {**PRINT, "scenes": [1, 3], "extra": 0}) == ["extra", "scenes"]
    assert differences({"a": {"b": 1}}, {"a": 2}) == ["a"]


def test_foreign_files_a_file_and_a_torn_marker_are_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    for overwrite in (False, True):          # someone else's folder: overwriting is never offered nor done
        with pytest.raises(OutputExistsError, match=r"is not empty and is not an experiment \(it has no "
                                                    r"marker.json\): nothing there is replaced; choose a new") as e:
            claim_folder(tmp_path, "marker.json", PRINT, **WORDS, overwrite=overwrite)
        assert "--elsewhere" not in str(e.value)
        assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]
    (tmp_path / "marker.json").write_text('{"format_ver')
    with pytest.raises(OutputExistsError, match=r"other settings; use"):       # unreadable: no detail to give
        claim_folder(tmp_path, "marker.json", PRINT, **WORDS)
    with pytest.raises(OutputExistsError, match="not a folder"):
        claim_folder(tmp_path / "notes.txt", "marker.json", PRINT, **WORDS)


def test_a_marker_the_work_writes_itself(tmp_path):
    """write=False (a checkpoint): the claim writes nothing, an unmarked folder is this work's unfinished start,
    and the marker is read by ``read``."""
    (tmp_path / "data").mkdir()
    assert claim_folder(tmp_path, "checkpoint.bin", PRINT, **WORDS, write=False) is False
    assert [p.name for p in tmp_path.iterdir()] == ["data"]
    (tmp_path / "checkpoint.bin").write_bytes(b"\x00" + json.dumps(PRINT).encode())
    read = lambda path: json.loads(path.read_bytes()[1:])  # noqa: E731
    assert claim_folder(tmp_path, "checkpoint.bin", PRINT, **WORDS, read=read, write=False) is True
    other = {**PRINT, "format_version": 2}
    with pytest.raises(OutputExistsError, match=r"\(different: format_version\)"):
        claim_folder(tmp_path, "checkpoint.bin", other, **WORDS, read=read, write=False)
    assert claim_folder(tmp_path, "checkpoint.bin", other, **WORDS, read=read, write=False, overwrite=True) is False
    assert read(tmp_path / "checkpoint.bin") == PRINT                   # left for the work to replace
