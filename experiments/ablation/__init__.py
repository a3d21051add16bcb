"""Ablation of the pair selection (paper section 3, Table 2): the informative pair against random, first-last and
Q1-Q3 on generated culverts with exact ground truth, plus a real SfM peer (COLMAP on all frames, ``colmap_peer``).
No bpy at import (scenes are rendered through ``synth.dataset.generate``), no matplotlib.

Modules, in the data's order: ``config`` (what runs: ``AblationConfig``, the scene recipe), ``definitions`` (the
metrics compared and what counts as a success), ``runs`` (``run_ablation``: the runs, resumed and reused, and
the files), ``aggregate`` (a row per strategy), ``paper_claim`` (the claim tested part by part), ``tables``
(``table.md``, ``table.csv``) and ``plot`` (``plot.png``).

Scenes: scene k (k = 0 .. scenes-1) is ``SHAPES[k % 2]`` x ``TRAJECTORIES[(k // 2) % 3]`` with seed
``seed + k`` (so six scenes cover circular/box x dolly/pan/tilt once); the list is written to ``ablation.json``
and to the tables. The random strategy is seeded with the scene's seed.

Output folder ``out``:
- ``ablation.json``: the resolved ``AblationConfig`` and the scene list: the fingerprint. A run into a folder with
  another fingerprint is refused (``OutputExistsError``); the same arguments resume and reuse;
- ``scenes/scene_XXXX/``: the generated datasets (``generate`` resumes an interrupted one, returns a complete one);
  ``scenes/scene_XXXX-<preset>/`` the same scene with another camera preset, for COLMAP only;
- ``runs/scene_XXXX/<strategy>/``: ``run.job.run``'s folder, and ``result.json`` (metrics, or the failure
  reason; written atomically, last: a run with a ``result.json`` is complete and is never redone);
  ``runs/scene_XXXX/colmap-<preset>/``: ``colmap_peer.run_colmap``'s folder and its ``result.json``;
- ``table.md`` (Table 2's layout plus the extra columns, the definitions, the claim, per-scene results, timings),
  ``table.csv`` (one row per strategy and COLMAP preset, column ``strategy``), ``plot.png`` (bars per metric) and
  ``summary.json`` (all of it as data, with 95 % bootstrap intervals over scenes). These are rewritten from the
  result files on every run.

Spread over machines: ``run_ablation(..., shard=Shard(i, n))`` (``--shard i/n`` or ``auto``) runs only the
scenes k with k % n == i into its own folder, whose ``ablation.json`` records the share and whose tables say
they cover a share; ``merge_ablation(out, folders)`` (``--merge``) checks that the folders are the n shares of
one ablation, every run finished, and writes the whole table into ``out`` from their ``result.json`` files
(nothing is run or copied).

Success, failures and the claim are defined once: ``definitions.SUCCESS_DEFINITION``,
``definitions.FAILURE_COUNTING``, ``colmap_peer.SUCCESS_DEFINITION`` and ``paper_claim.check_claim``. Nothing
here is tuned to make the claim hold.
"""
