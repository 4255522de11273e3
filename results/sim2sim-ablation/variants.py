"""Which part of the realistic fidelity costs the shipped actors on sim2sim_1 and sim2sim_2.

Run from the repository root: `python results/sim2sim-ablation/variants.py`. For each shipped
actor (`transfer`, `default`) it evaluates 200 trials per map with two partial fidelities and
writes `ACTOR_VARIANT.json` here:

- `realistic_r0175`: the realistic fidelity (acceleration limits, one sub-step of latency,
  Gaussian range noise, dropped beams) with the training robot's radius, 0.175 m;
- `default_r026`: the default fidelity with only the realistic robot's radius, 0.26 m.

The two ends are plain `eval.py` runs: `eval.py --actor A --map maps/sim2sim_1.yaml --map
maps/sim2sim_2.yaml --trials 200` (`A_default.json`) and the same with `--fidelity realistic`
(`A_realistic.json`). Each document's provenance lists the simulator settings it ran with
(`provenance.env`); its `fidelity` label names the base the variant changed.
"""

import dataclasses
from pathlib import Path

from jaxnav.config import EvalConfig
from jaxnav.run.evaluate import evaluate, plan

HERE = Path(__file__).resolve().parent
VARIANTS = {
    "realistic_r0175": ("realistic", 0.175),
    "default_r026": ("default", 0.26),
}
"""variant: (base fidelity, robot radius in metres)."""

for actor in ("transfer", "default"):
    for name, (fidelity, radius) in VARIANTS.items():
        cfg = EvalConfig(
            actor=actor,
            map=("maps/sim2sim_1.yaml", "maps/sim2sim_2.yaml"),
            trials=200,
            fidelity=fidelity,
            out=str(HERE / f"{actor}_{name}.json"),
        )
        p = plan(cfg)
        p = dataclasses.replace(p, env_cfg=dataclasses.replace(p.env_cfg, radius=radius))
        doc = evaluate(p)
        counts = {
            m: (r["successes"], r["collisions"], r["timeouts"]) for m, r in doc["maps"].items()
        }
        print(actor, name, counts, flush=True)
