"""The host side of one training run: the run folder, the chunked loop with its logs, periodic
evaluations, signals and checkpoints, and the resource checks. No argv is parsed here: the
command-line tools (`jaxnav.cli`) build the configs and call `jaxnav.run.loop.train`."""
