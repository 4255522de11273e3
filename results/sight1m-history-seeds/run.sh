cd /work/wt2 && . /work/main/.venv/bin/activate
OUT=/work/main/results/sight1m-history-seeds
A0=/work/main/runs/hist-seed0/actor.npz
actor() { case $1 in 0) echo $A0;; 1|2) echo /work/main/runs/hist-s12/seed$1/actor.npz;; *) echo /work/main/runs/hist-s345/seed$1/actor.npz;; esac; }
LOG=/work/main/runs/sight1m.log
for s in 0 1 2 3 4 5; do mkdir -p $OUT/seed$s
python eval.py --actor $(actor $s) --map maps/sim2sim_1.yaml --map maps/sim2sim_2.yaml --trials 200 --fidelity realistic --guide-lookahead 1 --out $OUT/seed$s/eval_sim2sim.json >> $LOG 2>&1
done
for s in 0 1 2 3 4 5; do
python -m jaxnav.experiments generalisation --actor $(actor $s) --trials 60 --guide-lookahead 1 --out $OUT/seed$s/eval_heldout.json >> $LOG 2>&1
done
echo done >> $LOG
