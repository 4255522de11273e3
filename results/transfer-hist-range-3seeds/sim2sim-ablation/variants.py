"""Which part of the realistic fidelity costs the transfer + history + radius-range seeds on
sim2sim_1 and sim2sim_2 (docs/results.md section 10).

Run from the repository root with the run folder's actors at `runs/transfer-hist-range/seedS/
actor.npz` (not committed: `train.py --preset transfer --env.obs-history 3
--env.history-stride 4 --env.radius-range 0.15 0.3 --num-seeds 3 --out runs/transfer-hist-range`):
`python results/transfer-hist-range-3seeds/sim2sim-ablation/variants.py`. For each seed it
evaluates 200 trials per map under three partial fidelities and writes `seedS_VARIANT.json`
here (the full realistic fidelity is the run's `eval_sim2sim.json`):

- `default_r0175`: the training simulator with the 0.175 m robot of the final evaluation;
- `default_r026`: the training simulator with the realistic robot's radius, 0.26 m;
- `realistic_r0175`: the realistic fidelity (acceleration limits, one sub-step of latency,
  Gaussian range noise, dropped beams) with the 0.175 m robot.

Each document's provenance lists the simulator settings it ran with (`provenance.env`).
"""

import dataclasses
import sys
from pathlib import Path

from jaxnav.config import EvalConfig
from jaxnav.run.evaluate import evaluate, plan

HERE = Path(__file__).resolve().parent
RUN = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/transfer-hist-range")
VARIANTS = {
    "default_r0175": ("default", 0.175),
    "default_r026": ("default", 0.26),
    "realistic_r0175": ("realistic", 0.175),
}
"""variant: (base fidelity, robot radius in metres)."""

for seed in (0, 1, 2):
    for name, (fidelity, radius) in VARIANTS.items():
        out = HERE / f"seed{seed}_{name}.json"
        if out.exists():
            continue
        cfg = EvalConfig(
            actor=str(RUN / f"seed{seed}" / "actor.npz"),
            map=("maps/sim2sim_1.yaml", "maps/sim2sim_2.yaml"),
            trials=200,
            fidelity=fidelity,
            out=str(out),
        )
        p = plan(cfg)
        p = dataclasses.replace(p, env_cfg=dataclasses.replace(p.env_cfg, radius=radius))
        doc = evaluate(p)
        counts = {
            m: (r["successes"], r["collisions"], r["timeouts"]) for m, r in doc["maps"].items()
        }
        print(seed, name, counts, flush=True)
