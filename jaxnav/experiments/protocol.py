"""The paper's protocol as data: maps, algorithms, rewards, the paper's numbers, the sweep
scales, and the configs (`jaxnav.config`) of each combination."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jaxnav.config import PRESETS, RunConfig, TrainConfig

TRAIN_MAPS = ("train_small", "train_medium", "train_large")
"""Training maps (§9 of docs/paper.md), as bundled map names (they load from any folder)."""
TEST_MAPS = ("test_1", "test_2", "test_3")
"""Test maps of Tables 3 and 4 (default fidelity)."""
SIM2SIM_MAPS = ("sim2sim_1", "sim2sim_2")
"""Second-fidelity maps of Table 5 (evaluated with `--fidelity realistic`)."""
ALGOS = ("sac", "td3")
REWARDS = ("cimurs", "hu", "grando", "ours")
"""In the paper's column order (Tables 3 and 4: Cimurs, Hu, Grando, ours)."""
TABLE5_COLUMNS = (("td3", "hu"), ("sac", "hu"), ("sac", "ours"))
"""The paper's Table 5 columns: TD3-Hu, SAC-Hu, SAC-ours."""
VARIANTS = ("paper", "sac_delayed")
"""`paper`: the paper's training (TD3 with the delayed terminal reward, SAC without);
`sac_delayed`: an extra variant, SAC with the delayed terminal reward as TD3 has it."""
DELAYED_HORIZON = 10
"""Transitions the delayed terminal reward is spread over (§7 of docs/paper.md: the last 10)."""
CI_LEVEL = "0.95"
"""Interval shown in the tables and used for the significance marks."""

PAPER = {
    "td3": {
        "test_1": {"cimurs": 63.4, "hu": 81.6, "grando": 56.2, "ours": 86.4},
        "test_2": {"cimurs": 51.4, "hu": 54.2, "grando": 36.6, "ours": 57.2},
        "test_3": {"cimurs": 18.2, "hu": 38.4, "grando": 33.8, "ours": 42.0},
    },
    "sac": {
        "test_1": {"cimurs": 80.2, "hu": 88.8, "grando": 64.8, "ours": 95.2},
        "test_2": {"cimurs": 61.0, "hu": 61.6, "grando": 45.2, "ours": 83.0},
        "test_3": {"cimurs": 35.6, "hu": 34.2, "grando": 31.6, "ours": 59.4},
    },
    "sim2sim": {
        "sim2sim_1": {"td3-hu": 75.0, "sac-hu": 83.5, "sac-ours": 91.0},
        "sim2sim_2": {"td3-hu": 72.5, "sac-hu": 76.5, "sac-ours": 92.5},
    },
}
"""Success rates (%) of the paper: Tables 3 (TD3), 4 (SAC) and 5 (CoppeliaSim maps 1-2)."""


@dataclass(frozen=True)
class Scale:
    """Budget of one combination at a sweep scale."""

    preset: str  # the preset (jaxnav.config.PRESETS) the combination starts from
    train: dict[str, Any]  # TrainConfig fields set over the preset (robots, budget, ...)
    agent: dict[str, Any]  # AgentConfig fields set over the preset (networks, batch)
    run: dict[str, Any]  # RunConfig fields set over the preset (logging, checkpoints)
    map_schedule: str  # EnvConfig.map_schedule
    train_eval_trials: int  # the run's own end-of-run evaluation on the training maps
    test_trials: int  # evaluation trials per test map
    sim2sim_trials: int  # evaluation trials per sim-to-sim map
    eval_max_steps: int  # evaluation timeout in steps (§8: 1500)
    curve_window: int  # episodes in the reward-curve moving average
    note: str  # what it is for and what it costs


SCALES: dict[str, Scale] = {
    "tiny": Scale(
        preset="smoke",
        train=dict(num_envs=4, total_steps=96, warmup_steps=32, buffer_size=256),
        agent=dict(batch_size=16, hidden=(16, 16)),
        run=dict(log_every=8, checkpoint_every=24),
        map_schedule="per-robot",
        train_eval_trials=1,
        test_trials=2,
        sim2sim_trials=2,
        eval_max_steps=40,
        curve_window=5,
        note="smoke-sized: about 35 s per combination on 2 CPU cores, nearly all of it "
        "compiling (about 15 s with a warm JAX compilation cache); tests, CI and the "
        "notebooks; the numbers mean nothing",
    ),
    "quick": Scale(
        preset="default",
        train=dict(num_envs=32, updates_per_iter=2, total_steps=512_000),
        agent={},
        run=dict(log_every=500, checkpoint_every=5000),
        map_schedule="global",
        train_eval_trials=15,
        test_trials=500,
        sim2sim_trials=200,
        eval_max_steps=1500,
        curve_window=500,
        note="the paper's protocol at laptop scale: default preset (2x256) with 32 robots and "
        "2 updates per iteration for 512 k transitions (~7 min on a quiet 2-core AMD CPU), "
        "global map switches every 500 episodes, then the paper's 500 trials per test map and "
        "200 per sim-to-sim map (~4 min, estimated from the eval benchmark): ~12 min per "
        "combination and seed, so 12 combinations x 3 seeds take an afternoon and resume "
        "across sittings",
    ),
    "full": Scale(
        preset="paper",
        train={},
        agent={},
        run={},
        map_schedule="global",
        train_eval_trials=200,
        test_trials=500,
        sim2sim_trials=200,
        eval_max_steps=1500,
        curve_window=500,
        note="the paper's protocol (§7-§8): 3x512 networks, one update per transition, "
        "20 000 episodes, global map switches every 500 episodes; 500 / 200 trials; for an "
        "accelerator",
    ),
}
"""Per-combination budgets of the sweep scales."""


@dataclass
class Combo:
    """One (algo, reward, seed) of the sweep and where its files go."""

    algo: str
    reward: str
    seed: int
    run_dir: Path
    variant: str = "paper"  # one of VARIANTS

    @property
    def key(self) -> str:
        """The table column it pools into: `<algo>-<reward>`, or `sac_delayed-<reward>`."""
        return f"{self.algo if self.variant == 'paper' else self.variant}-{self.reward}"

    @property
    def name(self) -> str:
        """`<key>-seed<k>`, the run folder's name."""
        return f"{self.key}-seed{self.seed}"

    @property
    def delayed_reward(self) -> bool:
        """Whether it trains with the delayed terminal reward (the paper: TD3 only)."""
        return self.algo == "td3" or self.variant == "sac_delayed"

    @property
    def test_json(self) -> Path:
        return self.run_dir / "eval_test.json"

    @property
    def sim2sim_json(self) -> Path:
        return self.run_dir / "eval_sim2sim.json"


def combos(out: Path, algos, rewards, seeds, variants=VARIANTS) -> list[Combo]:
    """The sweep's combinations in run order: seed, then variant, algo and reward (the
    `sac_delayed` variant only where SAC is among the algos)."""
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise ValueError(f"unknown variants {unknown}; expected some of {list(VARIANTS)}")
    kinds = [(v, a) for v in VARIANTS if v in variants for a in algos]
    kinds = [(v, a) for v, a in kinds if v == "paper" or a == "sac"]
    out_list = []
    for s in seeds:
        for v, a in kinds:
            for r in rewards:
                c = Combo(a, r, s, out, v)
                out_list.append(Combo(a, r, s, out / c.name, v))
    return out_list


def train_configs(combo: Combo, scale: Scale) -> tuple[TrainConfig, RunConfig]:
    """The configs a combination trains with: the scale's preset, the combination's algorithm,
    reward and seed, the delayed terminal reward over DELAYED_HORIZON steps where the variant
    has it, the three training maps, and the scale's budget and logging. The simulator is the
    `paper` preset's whatever the scale's preset (with the scale's map schedule), so that the
    options a preset adds for its own ends (stacked observations, radius ranges, other
    schedules) never reach the paper's protocol."""
    preset = PRESETS[scale.preset]
    env = PRESETS["paper"].train.env.replace(reward=combo.reward, map_schedule=scale.map_schedule)
    agent = preset.train.agent.replace(algo=combo.algo, **scale.agent)
    cfg = preset.train.replace(
        env=env,
        agent=agent,
        seed=combo.seed,
        maps=TRAIN_MAPS,
        delayed_reward=combo.delayed_reward,
        delayed_horizon=DELAYED_HORIZON,
        **scale.train,
    )
    run = preset.run.replace(
        out=str(combo.run_dir), eval_trials=scale.train_eval_trials, **scale.run
    )
    return cfg, run
