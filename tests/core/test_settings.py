"""One source per setting: the settings dataclasses give the CLI its flags and help, and settings files give them
back exactly."""
import dataclasses
import json

import pytest

from cipher.cipher_addon.cli import build_parser
from cipher.cipher_addon.cli.options import SECTIONS, config_from_args
from cipher.cipher_addon.core.base.errors import ConfigError, InputError
from cipher.cipher_addon.core.base.fields import field_docs
from cipher.cipher_addon.core.run.config import RunConfig, read_config
from cipher.cipher_addon.core.selection.pairs import SelectionConfig
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig


def _options(command: str) -> dict[str, tuple[str, ...]]:
    """{dest: option strings} of a sub-command's settings flags."""
    sub = build_parser()._subparsers._group_actions[0].choices[command]
    return {a.dest: tuple(a.option_strings) for a in sub._actions if "." in a.dest}


def test_every_setting_has_a_docstring_and_it_is_the_flags_help():
    parser = build_parser()._subparsers._group_actions[0].choices["run"]
    helps = {a.dest: a.help for a in parser._actions}
    for section, cls, _, _ in SECTIONS:
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(f.type) or f.name in ("selection", "reconstruction", "dense"):
                continue
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no docstring"
            assert helps[f"{section}.{f.name}"].startswith(docs[f.name].replace("%", "%%")[:40])


def test_the_same_setting_has_the_same_flag_in_every_command():
    select, reconstruct, run = _options("select"), _options("reconstruct"), _options("run")
    assert set(select) == {f"selection.{f.name}" for f in dataclasses.fields(SelectionConfig)}
    assert set(reconstruct) <= set(run) and set(select) <= set(run)
    for dest, flags in {**select, **reconstruct}.items():
        assert run[dest] == flags
    every = [flag for flags in run.values() for flag in flags]
    assert len(every) == len(set(every))                               # no flag means two settings
    assert run["selection.max_features"] == ("--max-features",)        # the first section keeps a shared name
    assert run["reconstruction.max_features"] == ("--recon-max-features",)
    assert run["dense.window"] == ("--dense-window",) and run["selection.window"] == ("--window",)


def _tuned() -> RunConfig:
    cfg = RunConfig(selection=SelectionConfig(method="q1-q3", features="sift", t_baseline=0.031, window=9),
                    reconstruction=ReconstructConfig(intrinsics=(200.0, 201.0, 127.5, 71.5), refine_steps=2,
                                                     complete=False),
                    semantics=False, segmenter="my-seg {image} {out}")
    cfg.reconstruction.dense.window = 9
    return cfg


def test_a_settings_file_gives_the_settings_back(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps(_tuned().to_json()))
    assert read_config(path) == _tuned()
    # A selection's JSON holds its section beside other keys; the others keep their defaults.
    path.write_text(json.dumps({"pair": [1, 4], "selection": dataclasses.asdict(_tuned().selection)}))
    assert read_config(path) == RunConfig(selection=_tuned().selection)


def test_flags_override_the_file_and_the_same_flags_give_the_same_settings(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps(_tuned().to_json()))
    parser = build_parser()
    args = parser.parse_args(["run", "in.mp4", "--out", "o", "--config", str(path), "--window", "12",
                              "--dense-window", "5", "--complete", "--intrinsics", "1,2,3,4"])
    cfg = config_from_args(args)
    assert cfg.selection.window == 12 and cfg.reconstruction.dense.window == 5 and cfg.reconstruction.complete
    assert cfg.reconstruction.intrinsics == (1.0, 2.0, 3.0, 4.0)
    assert cfg.selection.t_baseline == 0.031 and cfg.segmenter == "my-seg {image} {out}"     # from the file
    again = config_from_args(parser.parse_args(["select", "in.mp4", "--config", str(path), "--window", "12"]))
    assert again.selection == cfg.selection


@pytest.mark.parametrize("content, message", [
    ({"selection": {"t_baselin": 0.1}}, "unknown setting t_baselin"),
    ({"selection": {"window": "ten"}}, "selection.window must be int"),
    ({"reconstruction": {"dense": {"levels": 2.5}}}, "reconstruction.dense.levels must be int"),
    ({"reconstruction": {"intrinsics": [1, 2, "x", 4]}}, "reconstruction.intrinsics must be a list of numbers"),
    ({"run": {"semantics": "yes"}}, "semantics must be bool"),
    ({"selection": {"method": "best"}}, "select.method must be one of"),
])
def test_bad_settings_are_named(tmp_path, content, message):
    path = tmp_path / "config.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ConfigError, match=message):
        config_from_args(build_parser().parse_args(["run", "in.mp4", "--out", "o", "--config", str(path)]))


def test_files_that_are_no_settings_are_refused(tmp_path):
    (tmp_path / "a.json").write_text("[1, 2]")
    (tmp_path / "b.json").write_text('{"pair": [1, 2]}')
    (tmp_path / "c.json").write_text("{not json")
    for name, message in (("a.json", "JSON object"), ("b.json", "holds no settings"), ("c.json", "not a JSON"),
                          ("missing.json", "cannot read")):
        with pytest.raises(InputError, match=message):
            read_config(tmp_path / name)
