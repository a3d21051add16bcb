"""Spreading a long command over machines: ``--shard I/N`` takes the items k with k % N == I; ``--shard auto``
reads the index (and the count) from the job array of the scheduler that started the process.

Schedulers read by ``auto``:
- SLURM job arrays (``sbatch --array=0-7``): ``SLURM_ARRAY_TASK_ID`` less ``SLURM_ARRAY_TASK_MIN`` is the
  index, ``SLURM_ARRAY_TASK_COUNT`` the count;
- Kubernetes indexed Jobs (``completionMode: Indexed``): ``JOB_COMPLETION_INDEX`` is the index; Kubernetes
  does not tell a pod the count, so it is given: ``--shard auto/8`` (with ``completions: 8``).
``auto/N`` also works under SLURM, and is refused there when N is not the array's count."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Mapping

from .errors import ConfigError

SHARD_HELP = ("I/N: only the items k with k %% N == I (0 <= I < N); 'auto' or 'auto/N': I (and N) from a SLURM "
              "job array or a Kubernetes indexed Job (give N there)")
"""The help of every ``--shard`` flag (argparse-escaped)."""


@dataclass(frozen=True)
class Shard:
    """Share ``index`` of ``count``: the items k with k % count == index."""
    index: int = 0
    count: int = 1

    def __contains__(self, k: int) -> bool:
        return k % self.count == self.index

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def parse_shard(text: str, environ: Mapping[str, str] | None = None) -> Shard:
    """``"I/N"``, ``"auto"`` or ``"auto/N"`` -> the ``Shard`` (``environ``: the environment, default the process's)."""
    env = os.environ if environ is None else environ
    head, _, tail = str(text).strip().partition("/")
    if head == "auto":
        count = _whole(tail, text) if tail else None
        return _from_scheduler(env, count, text)
    if not tail:
        raise ConfigError(f"--shard must look like I/N, auto or auto/N, got {text!r}")
    return _checked(_whole(head, text), _whole(tail, text), text)


def _whole(value: str, text: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise ConfigError(f"--shard must look like I/N, auto or auto/N, got {text!r}") from None


def _checked(index: int, count: int, text: str) -> Shard:
    if not (count >= 1 and 0 <= index < count):
        raise ConfigError(f"--shard I/N needs 0 <= I < N, got {text!r} (index {index}, count {count})")
    return Shard(index, count)


def _from_scheduler(env: Mapping[str, str], count: int | None, text: str) -> Shard:
    if "SLURM_ARRAY_TASK_ID" in env:
        try:
            index = int(env["SLURM_ARRAY_TASK_ID"]) - int(env.get("SLURM_ARRAY_TASK_MIN", "0"))
            slurm_count = int(env["SLURM_ARRAY_TASK_COUNT"])
        except (KeyError, ValueError):
            raise ConfigError("--shard auto: SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is missing or "
                              "not a number (start the job with sbatch --array=0-N)") from None
        if count is not None and count != slurm_count:
            raise ConfigError(f"--shard {text}: the SLURM array has {slurm_count} tasks, not {count}")
        return _checked(index, slurm_count, text)
    if "JOB_COMPLETION_INDEX" in env:
        if count is None:
            raise ConfigError("--shard auto under a Kubernetes indexed Job needs the count: --shard auto/N, N "
                              "being the Job's completions")
        try:
            index = int(env["JOB_COMPLETION_INDEX"])
        except ValueError:
            raise ConfigError(f"--shard auto: JOB_COMPLETION_INDEX is not a number: "
                              f"{env['JOB_COMPLETION_INDEX']!r}") from None
        return _checked(index, count, text)
    raise ConfigError(f"--shard {text}: no job array found (neither SLURM_ARRAY_TASK_ID nor JOB_COMPLETION_INDEX "
                      "is set); give the share as I/N")
