#!/bin/bash
# A: uninterrupted; B: SIGTERM at ~7000 steps then rerun (resumes from the SIGTERM checkpoint);
# C: SIGKILL at ~7000 then rerun (resumes from the periodic checkpoint at 5000)
PY=/work/main/.venv/bin/python; D=/work/main/experiments/peer_lizhi.py; PEER=/work/peers/MARL-code-pytorch
common="--peer-dir $PEER --algorithm MATD3 --task simple_spread --seed 11 --total-timesteps 10000 --checkpoint-every 5000 --eval-frequency 5000 --eval-episodes 8 --final-eval-episodes 16"
export OMP_NUM_THREADS=1
$PY $D $common --work-dir A > A.out 2>&1
for mode in B C; do
  $PY $D $common --work-dir $mode > $mode.1.out 2>&1 &
  pid=$!
  while ! grep -q "total_steps:5000" $mode.1.out 2>/dev/null; do sleep 2; done
  sleep 45
  if [ $mode = B ]; then kill -TERM $pid; else pkill -KILL -f "work-dir $mode" ; pkill -KILL -f "MADDPG_MATD3_main.py.*seed 11 --max_train_steps 10000" ; fi
  wait $pid
  $PY $D $common --work-dir $mode > $mode.2.out 2>&1
done
echo finished
