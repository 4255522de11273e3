"""`python train.py`: the command line over the configs of `jaxnav.config`, then `jaxnav.run`.

Every field of `TrainConfig` (with its `EnvConfig` under `--env.` and `AgentConfig` under
`--agent.`), `RunConfig` and `LaunchConfig` is a flag documented by its docstring; `--preset`
and `--fidelity` choose the values the flags start from, and `--help` shows them.
`--resume RUN` alone continues a run with the configs recorded in its config.json.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from jaxnav.config import (
    FIDELITIES,
    PRESETS,
    ConfigError,
    LaunchConfig,
    RunConfig,
    TrainConfig,
    fidelity_config,
)

ALIASES = {
    "--algo": "--agent.algo",
    "--reward": "--env.reward",
    "--hidden": "--agent.hidden",
    "--batch-size": "--agent.batch-size",
    "--map-schedule": "--env.map-schedule",
}
"""Short spellings of often-used flags and the flag each one stands for."""


@dataclass(frozen=True)
class TrainArgs:
    """The command line of `python train.py` (built by `parse`)."""

    train: Annotated[TrainConfig, tyro.conf.arg(name="")]
    run: Annotated[RunConfig, tyro.conf.arg(name="")]
    launch: Annotated[LaunchConfig, tyro.conf.arg(name="")] = LaunchConfig()
    preset: str = "default"
    """Base settings the other flags override (see the list above)."""
    fidelity: str = "default"
    """Simulator fidelity applied to the preset's env: default, or realistic (acceleration
    limits, latency, Gaussian range noise, dropped beams, radius 0.26 m; §9)."""
    resume: str | None = None
    """Continue the run in this folder from its latest good checkpoint, with the settings in
    its config.json; flags beside it may only raise the budget (--total-steps,
    --total-episodes). A folder without a checkpoint starts over."""


def description(preset: str) -> str:
    """The `--help` text above the flags."""
    from jaxnav.run.loop import EXIT_CODES

    presets = "\n".join(f"  {name}: {p.summary}" for name, p in PRESETS.items())
    aliases = ", ".join(f"{a} = {b}" for a, b in ALIASES.items())
    codes = ", ".join(f"{code} {what}" for code, what in EXIT_CODES.items())
    return (
        "Train a LiDAR navigation policy (SAC or TD3) on occupancy maps.\n\n"
        f"Defaults shown are those of --preset {preset}. Presets:\n{presets}\n\n"
        f"Aliases: {aliases}.\n\n"
        "Ctrl-C (SIGINT) or SIGTERM: checkpoint at the end of the current chunk, print the "
        "resume command and exit (a second signal stops at once; the last checkpoint stays "
        f"usable). Exit codes: {codes}."
    )


def _expand_aliases(argv: list[str]) -> list[str]:
    out = []
    for arg in argv:
        name, eq, value = arg.partition("=")
        out.append(ALIASES.get(name, name) + eq + value if name in ALIASES else arg)
    return out


def _base(argv: list[str]) -> TrainArgs:
    """The values the flags start from: the preset and fidelity named in `argv`, or, with
    --resume, the run's config.json (ConfigError if that cannot be read or conflicts)."""
    from jaxnav.run.folder import read_config

    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    for flag in ("--preset", "--fidelity", "--resume"):
        pre.add_argument(flag)
    known, _ = pre.parse_known_args(argv)
    if known.resume and (Path(known.resume) / "config.json").exists():
        try:
            saved = read_config(Path(known.resume))
        except ConfigError as err:
            raise ConfigError(f"cannot resume {known.resume}: {err}") from err
        for flag, given, was in (
            ("--preset", known.preset, saved.preset),
            ("--fidelity", known.fidelity, saved.fidelity),
        ):
            if given is not None and given != was:
                raise ConfigError(
                    f"{flag} {given}: the run in {known.resume} was trained with {flag} {was}; "
                    "--resume continues it with the settings in its config.json"
                )
        return TrainArgs(
            saved.train,
            saved.run.replace(out=None),
            preset=saved.preset,
            fidelity=saved.fidelity,
            resume=known.resume,
        )
    preset = known.preset if known.preset in PRESETS else "default"
    if known.preset is not None and known.preset not in PRESETS:
        raise ConfigError(f"--preset {known.preset!r}: expected one of {tuple(PRESETS)}")
    fidelity = known.fidelity or "default"
    if fidelity not in FIDELITIES:
        raise ConfigError(f"--fidelity {fidelity!r}: expected one of {tuple(FIDELITIES)}")
    base = PRESETS[preset]
    train = base.train.replace(env=fidelity_config(fidelity, base.train.env))
    return TrainArgs(train, base.run, preset=preset, fidelity=fidelity)


def parse(argv: list[str] | None = None) -> TrainArgs:
    """TrainArgs from the command line (`sys.argv[1:]` when None); ConfigError naming the flag
    for a value that cannot run. `--help` prints the flags with the chosen preset's values."""
    argv = _expand_aliases(list(sys.argv[1:] if argv is None else argv))
    base = _base(argv)
    try:
        args = tyro.cli(
            TrainArgs,
            default=base,
            args=argv,
            description=description(base.preset),
            prog="train.py",
        )
    except ValueError as err:  # a config's own validation (ConfigError is a ValueError)
        raise ConfigError(str(err)) from err
    check(args.train)
    return args


def check(cfg: TrainConfig) -> None:
    """ConfigError for a TrainConfig that its own validation accepts but a run cannot use."""
    from jaxnav.rewards import available_rewards, get_reward

    if not cfg.total_steps and not cfg.total_episodes:
        raise ConfigError("set --total-steps or --total-episodes (one of them must be > 0)")
    if cfg.env.reward not in available_rewards():
        raise ConfigError(f"--env.reward {cfg.env.reward!r}: expected one of {available_rewards()}")
    try:
        get_reward(cfg.env.reward, env=cfg.env, **cfg.env.reward_constants.overrides())
    except ValueError as err:
        raise ConfigError(f"--env.reward-constants: {err}") from err


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python train.py`; returns the exit status."""
    from jaxnav.run.loop import start

    try:
        args = parse(argv)
    except ConfigError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    return start(
        args.train,
        args.run,
        resume=args.resume,
        preset=args.preset,
        fidelity=args.fidelity,
        launch=args.launch,
    )
