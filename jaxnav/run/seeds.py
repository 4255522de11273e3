"""Several seeds in one run (`RunConfig.num_seeds`): a seed folder each, one program for all.

`jaxnav.training.make_train(num_seeds=K)` gives every Runner leaf a leading seed axis. The run
folder RUN then holds RUN/config.json for the batch and RUN/seed<S>/ for each seed S: a complete
single-seed run folder (its own config.json with that seed, metrics.csv with a `seed` column,
checkpoints, actor.npz, summary.json), so `eval.py --run RUN/seed<S>` and the notebooks read it
as any run, and `train.py --resume RUN/seed<S>` continues that seed alone. `--resume RUN`
restores every seed's checkpoint at the newest iteration all of them have and stacks them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def seed_list(first: int, num_seeds: int) -> list[int]:
    """The seeds of a run: `first`, `first + 1`, ..., `num_seeds` of them."""
    return [first + i for i in range(num_seeds)]


def seed_dirs(run_dir: Path, seeds: list[int]) -> list[Path]:
    """Where each seed's files go: the run folder itself for one seed, else RUN/seed<S>."""
    return [run_dir] if len(seeds) == 1 else [run_dir / f"seed{s}" for s in seeds]


def seed_keys(seeds: list[int]):
    """`init`'s key: PRNGKey(seed) for one seed, else the stacked keys [K, 2]."""
    import jax
    import jax.numpy as jnp

    keys = [jax.random.PRNGKey(s) for s in seeds]
    return keys[0] if len(keys) == 1 else jnp.stack(keys)


def part(tree: Any, index: int, num_seeds: int) -> Any:
    """Seed `index` of a seed-batched tree (the tree itself when there is one seed)."""
    import jax

    if num_seeds == 1:
        return tree
    return jax.tree_util.tree_map(lambda x: x[index], tree)


def stack(parts: list) -> Any:
    """The seed-batched tree of per-seed trees (the tree itself for one)."""
    import jax
    import jax.numpy as jnp

    if len(parts) == 1:
        return parts[0]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *parts)


def lockstep(value) -> int:
    """The value every seed shares (iterations, env steps): the first element as an int."""
    return int(np.asarray(value).reshape(-1)[0])


class SeedCheckpointers:
    """One `Checkpointer` per seed folder, used as one: `save` writes each seed's slice,
    `restore` stacks them back from the newest iteration every seed folder has."""

    def __init__(self, dirs: list[Path], keep: int):
        from jaxnav.checkpoint import Checkpointer

        self.dirs = dirs
        self.ckpts = [Checkpointer(d / "checkpoints", keep=keep) for d in dirs]
        self.skipped: list[str] = []

    def latest_step(self) -> int | None:
        """The newest iteration every seed has a checkpoint of (None when there is none)."""
        common = set.intersection(*(set(c.all_steps()) for c in self.ckpts))
        return max(common) if common else None

    def restore(self, like) -> tuple[Any, dict]:
        """(stacked runner, the first seed's metadata) at `latest_step`."""
        from jaxnav.checkpoint import CheckpointError

        step = self.latest_step()
        if step is None:
            raise CheckpointError(
                "the seed folders have no checkpoint of one same iteration: "
                + "; ".join(
                    f"{d}: {c.all_steps()}" for d, c in zip(self.dirs, self.ckpts, strict=True)
                )
            )
        k = len(self.ckpts)
        restored = [c.restore(step, like=part(like, i, k)) for i, c in enumerate(self.ckpts)]
        return stack([r for r, _ in restored]), restored[0][1]

    def save(self, step: int, runner, metadata: dict, light: bool = False) -> None:
        """Write seed i's slice of `runner` into seed folder i (`metadata` with its episodes)."""
        k = len(self.ckpts)
        for i, c in enumerate(self.ckpts):
            mine = part(runner, i, k)
            c.save(step, mine, {**metadata, "episodes": int(mine.episodes)}, light)

    def close(self) -> None:
        """Close every seed's checkpointer."""
        for c in self.ckpts:
            c.close()
