#!/usr/bin/env bash
# The reference run's steps on a leased GPU machine that has torch but no lerobot and no network
# (README "Reference results"). On a GPU workstation of your own you need none of this: install
# edgeflow[host] and run `dvc repro train` with the reference profile.
#
#   lease.sh install DIR        pip-install the wheels in DIR into .gpu/site (no index, no deps)
#   lease.sh check              GPU, torch, and the import chain of the train stage
#   lease.sh join               rebuild artifacts/collect/dataset and artifacts/dataset from .gpu/x*/
#   lease.sh train POLICY...    start train@POLICY detached (setsid), logs in .gpu/logs/POLICY.log
#   lease.sh watch SECONDS      follow the logs until every training exits or SECONDS pass
#   lease.sh latency            PyTorch inference paths of the trained ACT (batch 1) -> $OUT/latency.json
#   lease.sh fetch POLICY A-B   slices A..B of artifacts/train/POLICY (15 MiB each) -> $OUT
set -uo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-python3}
export PYTHONPATH="$PWD/.gpu/site:$PWD/src" EDGEFLOW_TRACKING=0 HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 PYTHONUNBUFFERED=1
PARAMS=.gpu/cfg/params.yaml
mkdir -p .gpu/site .gpu/logs

case "${1:-}" in
  install)
    $PY -m pip install -q --no-index --no-deps --no-compile --disable-pip-version-check --target .gpu/site "$2"/*.whl
    echo "installed $(ls "$2" | wc -l) wheels from $2"; du -sh .gpu/site ;;
  check)
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc; free -g | head -2
    $PY - <<'PY'
import time, torch, numpy
t = time.time()
import lerobot.policies.act.modeling_act, lerobot.policies.diffusion.modeling_diffusion  # noqa: F401
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401
import edgeflow.training.stage  # noqa: F401
print("torch", torch.__version__, "numpy", numpy.__version__, "cuda", torch.cuda.is_available(),
      torch.cuda.get_device_name(0) if torch.cuda.is_available() else "", f"imports {time.time() - t:.1f}s")
PY
    ;;
  join)
    $PY -m edgeflow.reference.slices join .gpu artifacts/collect/dataset --name dataset
    rm -rf artifacts/dataset && mkdir -p artifacts && cp -r .gpu/x2/dataset_stage artifacts/dataset
    du -sh artifacts/collect/dataset artifacts/dataset ;;
  train)
    shift
    for pol in "$@"; do
      setsid nohup $PY stages/train.py "$pol" --params "$PARAMS" > ".gpu/logs/$pol.log" 2>&1 < /dev/null &
      echo "$!" > ".gpu/logs/$pol.pid"; echo "started train@$pol (pid $!)"
    done ;;
  watch)
    end=$((SECONDS + $2))
    while [ $SECONDS -lt $end ]; do
      alive=0
      for f in .gpu/logs/*.pid; do [ -e "$f" ] && kill -0 "$(cat "$f")" 2>/dev/null && alive=1; done
      [ $alive -eq 0 ] && break
      sleep 20
    done
    for f in .gpu/logs/*.log; do
      echo "== $f"; tr '\r' '\n' < "$f" | grep -v "^\s*$" | grep -E "step/s|steps|loss|Error|error|Traceback|wrote|WARN|W " | tail -4
    done
    nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader ;;
  latency)
    $PY -m edgeflow.reference.torch_latency --checkpoint artifacts/train/act/pretrained_model --out "$OUT/latency.json" \
      --min-duration-s "${2:-3}" ;;
  fetch)
    lo=${3%-*}; hi=${3#*-}
    $PY -m edgeflow.reference.slices split "artifacts/train/$2" "$OUT" --part-mib 15 --only "$lo-$hi" ;;
  *) sed -n 2,16p "$0"; exit 2 ;;
esac
