"""Shares of a long command (core/base/shard.py): I/N by hand, or read from a SLURM array or a Kubernetes Job."""
import pytest

from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.cipher_addon.core.base.shard import Shard, parse_shard


def test_shares_split_the_items_exactly_once():
    shards = [parse_shard(f"{i}/3", {}) for i in range(3)]
    assert [[k for k in range(8) if k in s] for s in shards] == [[0, 3, 6], [1, 4, 7], [2, 5]]
    assert parse_shard("0/1", {}) == Shard() and str(parse_shard("2/5", {})) == "2/5"


def test_auto_reads_the_scheduler():
    slurm = {"SLURM_ARRAY_TASK_ID": "12", "SLURM_ARRAY_TASK_MIN": "10", "SLURM_ARRAY_TASK_COUNT": "4"}
    assert parse_shard("auto", slurm) == Shard(2, 4) == parse_shard("auto/4", slurm)
    assert parse_shard("auto/8", {"JOB_COMPLETION_INDEX": "5"}) == Shard(5, 8)


@pytest.mark.parametrize("text, env, message", [
    ("3", {}, "look like I/N"), ("a/b", {}, "look like"), ("4/4", {}, "0 <= I < N"), ("0/0", {}, "0 <= I < N"),
    ("auto", {}, "no job array"), ("auto", {"JOB_COMPLETION_INDEX": "1"}, "needs the count"),
    ("auto/3", {"SLURM_ARRAY_TASK_ID": "0", "SLURM_ARRAY_TASK_COUNT": "4"}, "has 4 tasks, not 3"),
    ("auto", {"SLURM_ARRAY_TASK_ID": "0"}, "SLURM_ARRAY_TASK_COUNT"),
    ("auto/2", {"JOB_COMPLETION_INDEX": "2"}, "0 <= I < N"),
])
def test_bad_shares_are_refused_by_name(text, env, message):
    with pytest.raises(ConfigError, match=message):
        parse_shard(text, env)
