#!/usr/bin/env bash
# One device session of issue "paper-size ACT learns to see": reference-small ACT + paper-size candidates
# side by side on one GPU. Run from the device repo root: bash .gpu/h35/plan.sh PHASE
set -uo pipefail
LS=".device-carry/h35/scripts/gpu/lease.sh"
R=/root/l
export PYTHONUNBUFFERED=1
CANDS="${CANDS:-A B C}"
home() { echo "$R/$1"; }
case "$1" in
  install)   # call 1: wheels into the small run's site, links for the candidates, check
    mkdir -p $R/small && LEASE_HOME=$R/small bash $LS install .whl/act || exit 1
    for c in $CANDS; do mkdir -p $R/$c; [ -e $R/$c/site ] || ln -s $R/small/site $R/$c/site; done
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee $OUT/gpu.txt $R/gpu.txt
    nproc; free -g | head -2
    cd $R/small/w && PYTHONPATH=$R/small/site:$PWD/src python3 -c "
import time, torch; t=time.time()
import lerobot.policies.act.modeling_act, lerobot.policies.factory
from lerobot.datasets.lerobot_dataset import LeRobotDataset
import edgeflow.training.train, edgeflow.training.health, edgeflow.training.norm
print('torch', torch.__version__, torch.cuda.get_device_name(0), f'imports {time.time()-t:.1f}s')" ;;
  small)     # call 2: stage + join reference-small, start its ACT; stage the first paper-size slices
    LEASE_HOME=$R/small bash $LS stage .gpu/s1 .gpu/cfg || exit 1
    LEASE_HOME=$R/small bash $LS join || exit 1
    LEASE_HOME=$R/small PARAMS=$R/small/g/cfg/small.yaml bash $LS train act
    if [ -d .gpu/r1 ]; then LEASE_HOME=$R/A bash $LS stage .gpu/r1; fi ;;
  stage)     # middle calls: more paper-size slices
    shift; LEASE_HOME=$R/A bash $LS stage "$@" ;;
  cands)     # last data call: join the paper-size dataset, start the candidates
    shift; [ $# -gt 0 ] && { LEASE_HOME=$R/A bash $LS stage "$@" || exit 1; }
    [ -d .gpu/cfg ] && LEASE_HOME=$R/small bash $LS stage .gpu/cfg   # the candidates' params, sized to the time left
    LEASE_HOME=$R/A bash $LS join || exit 1
    for c in $CANDS; do
      mkdir -p $R/$c/w/artifacts
      [ $c = A ] || { rm -rf $R/$c/w/artifacts/collect $R/$c/w/artifacts/dataset; cp -al $R/A/w/artifacts/collect $R/A/w/artifacts/dataset $R/$c/w/artifacts/; }
      LEASE_HOME=$R/$c PARAMS=$R/small/g/cfg/$c.yaml bash $LS train act
    done
    sleep 60; tail -n 5 $R/*/logs/act.log; nvidia-smi ;;
  resume)    # wait for the first runs to end, then resume small and B alone for a short second run
    end=$((SECONDS + ${2:-400}))
    while [ $SECONDS -lt $end ]; do
      alive=0; for h in small B; do kill -0 "$(cat $R/$h/logs/act.pid)" 2>/dev/null && alive=1; done
      [ $alive -eq 0 ] && break; sleep 5
    done
    LEASE_HOME=$R/small bash $LS stage .gpu/cfg2 || exit 1
    for h in small B; do
      tr '\r' '\n' < $R/$h/logs/act.log | grep -E "train@act:|Error|Traceback" | tail -2
      mv $R/$h/logs/act.log $R/$h/logs/act.run1.log
      LEASE_HOME=$R/$h PARAMS=$R/small/g/cfg2/${h}2.yaml bash $LS train act
    done ;;
  watch)     # wait, then the state of every run
    sleep "$2"
    for h in small $CANDS; do echo "== $h"; tr '\r' '\n' < $R/$h/logs/act.log | grep -E "step [0-9]+ (sees|is BLIND)|train@act:|Error|Traceback" | tail -3; done
    nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader ;;
  bundle)    # wait for every run to end (or $2 s), pack the small ACT, bring the candidates' curves
    end=$((SECONDS + ${2:-600}))
    while [ $SECONDS -lt $end ]; do
      alive=0; for h in small $CANDS; do kill -0 "$(cat $R/$h/logs/act.pid)" 2>/dev/null && alive=1; done
      [ $alive -eq 0 ] && break; sleep 10
    done
    LEASE_HOME=$R/small bash $LS pack act
    mkdir -p /tmp/bundle
    for h in small $CANDS; do
      mkdir -p /tmp/bundle/$h; a=$R/$h/w/artifacts/train
      cp $a/act/train.json $a/act/loss.csv $a/act/health.csv /tmp/bundle/$h/ 2>/dev/null
      ck=$(ls -td $a/checkpoints/act/*/0*/ 2>/dev/null | head -1); [ -n "$ck" ] && cp $ck/history.csv $ck/health.csv /tmp/bundle/$h/ 2>/dev/null
      tr '\r' '\n' < $R/$h/logs/act.log | grep -v "^\s*$" | grep -v "it/s\]$\|step/s\]$" | tail -400 > /tmp/bundle/$h/act.log.txt
      [ -f $R/$h/logs/act.run1.log ] && tr '\r' '\n' < $R/$h/logs/act.run1.log | grep -v "^\s*$" | grep -v "it/s\]$\|step/s\]$" | tail -400 > /tmp/bundle/$h/act.run1.log.txt
      cp $R/small/g/cfg2/${h}2.yaml /tmp/bundle/$h/params.run2.yaml 2>/dev/null
      cp $R/small/g/cfg/$h.yaml /tmp/bundle/$h/params.yaml 2>/dev/null
    done
    cp $R/gpu.txt /tmp/bundle/ 2>/dev/null; nvidia-smi > /tmp/bundle/nvidia-smi.txt
    tar -czf $OUT/bundle.tgz -C /tmp bundle; ls -la $OUT
    python3 .device-carry/h35/rank.py /tmp/bundle $CANDS | tee /root/l/rank.txt ;;
  pack)      # pack candidate $2 (or the rank's Nth: best1, best2)
    c=$2; case $c in best*) c=$(sed -n "${c#best}p" /root/l/rank.txt | awk '{print $1}');; esac
    echo "packing candidate $c"; LEASE_HOME=$R/$c bash $LS pack act && echo $c > $OUT/candidate.txt ;;
esac
