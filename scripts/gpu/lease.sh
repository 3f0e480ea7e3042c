#!/usr/bin/env bash
# The reference run's steps on a leased GPU machine that has torch but no lerobot and no network
# (README "Reference results"). On a GPU workstation of your own you need none of this: install
# edgeflow[host] and run `dvc repro train` with the reference profile.
#
# The device tool mirrors carried folders per call (a folder carried once can be gone at the next call),
# so everything lives outside the synced tree, under $LEASE_HOME (default /root/lease): the wheels' site,
# the dataset slices, and a copy of the repository that training runs in. Two runs side by side on one
# GPU: a second LEASE_HOME whose site is a link to the first's (mkdir -p B; ln -s A/site B/site).
#
#   lease.sh install DIR        (DIR from scripts/gpu/wheels.sh) pip-install the wheels in DIR into $LEASE_HOME/site (no index, no deps)
#   lease.sh stage DIR...       copy carried folders (dataset slices, .gpu/cfg) into $LEASE_HOME/g
#   lease.sh check              GPU, torch, and the import chain of the train stage
#   lease.sh join               rebuild artifacts/collect/dataset and artifacts/dataset from the staged slices
#   lease.sh train POLICY...    start train@POLICY detached (setsid), logs in $LEASE_HOME/logs/POLICY.log
#   lease.sh watch SECONDS      follow the logs until every training exits or SECONDS pass
#   lease.sh latency            PyTorch inference paths of the trained ACT (batch 1) -> $OUT/latency.json
#   lease.sh fetch POLICY A-B   slices A..B of artifacts/train/POLICY (15 MiB each) -> $OUT
#   lease.sh pack POLICY        the newest inference weights of POLICY (final output, else the newest
#                               checkpoint; bf16, no VAE encoder, ~45 MiB for the reference ACT), its
#                               train.json or history and the log's tail -> $OUT (6 files at most)
set -uo pipefail
# carried folders are named relative to where this is called from (the device's checkout root), which
# need not be the copy of the repository this script lives in
CALLER=$PWD
cd "$(dirname "$0")/../.."
PY=${PY:-python3}
L=${LEASE_HOME:-/root/lease}
mkdir -p "$L/site" "$L/g" "$L/logs" "$L/w"
# the repository's tracked tree, refreshed each call; artifacts/ there survives
tar --exclude=./.whl --exclude=./.gpu --exclude=./artifacts --exclude=./.git -cf - . | tar -xf - -C "$L/w"
OUT_DIR=${OUT:-/tmp}
cd "$L/w"
export PYTHONPATH="$L/site:$PWD/src" EDGEFLOW_TRACKING=0 HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 PYTHONUNBUFFERED=1
PARAMS=${PARAMS:-$L/g/cfg/params.yaml}

case "${1:-}" in
  install)
    $PY -m pip install -q --no-index --no-deps --no-compile --disable-pip-version-check --target "$L/site" "$CALLER/$2"/*.whl
    echo "installed $(ls "$CALLER/$2" | wc -l) wheels from $2"; du -sh "$L/site" ;;
  stage)
    shift
    for d in "$@"; do cp -r "$CALLER/$d" "$L/g/" || { echo "stage: $d not found under $CALLER; carry it" >&2; exit 1; }; echo "staged $d"; done; ls "$L/g" ;;
  check)
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader; nproc; free -g | head -2
    $PY - <<'PY'
import time, torch, numpy
t = time.time()
import lerobot.policies.act.modeling_act, lerobot.policies.diffusion.modeling_diffusion  # noqa: F401
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401
import edgeflow.training.train  # noqa: F401
print("torch", torch.__version__, "numpy", numpy.__version__, "cuda", torch.cuda.is_available(),
      torch.cuda.get_device_name(0) if torch.cuda.is_available() else "", f"imports {time.time() - t:.1f}s")
PY
    ;;
  join)
    $PY -m edgeflow.reference.slices join "$L/g" artifacts/collect/dataset --name dataset
    ds=$(find "$L/g" -maxdepth 2 -type d -name dataset_stage | head -1)
    [ -n "$ds" ] || { echo "join: no dataset_stage folder staged under $L/g" >&2; exit 1; }
    rm -rf artifacts/dataset && mkdir -p artifacts && cp -r "$ds" artifacts/dataset
    du -sh artifacts/collect/dataset artifacts/dataset ;;
  train)
    shift
    for pol in "$@"; do
      setsid nohup $PY -m edgeflow.training.stages.train "$pol" --params "$PARAMS" > "$L/logs/$pol.log" 2>&1 < /dev/null &
      echo "$!" > "$L/logs/$pol.pid"; echo "started train@$pol (pid $!)"
    done ;;
  watch)
    end=$((SECONDS + $2))
    while [ $SECONDS -lt $end ]; do
      alive=0
      for f in "$L"/logs/*.pid; do [ -e "$f" ] && kill -0 "$(cat "$f")" 2>/dev/null && alive=1; done
      [ $alive -eq 0 ] && break
      sleep 20
    done
    for f in "$L"/logs/*.log; do
      echo "== $f"; tr '\r' '\n' < "$f" | grep -v "^\s*$" | grep -E "step/s|steps|loss|Error|error|Traceback|wrote|WARN|W " | tail -4
    done
    nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader ;;
  latency)
    $PY -m edgeflow.reference.torch_latency --checkpoint artifacts/train/act/pretrained_model --out "$OUT_DIR/latency.json" \
      --min-duration-s "${2:-3}" ;;
  fetch)
    lo=${3%-*}; hi=${3#*-}
    $PY -m edgeflow.reference.slices split "artifacts/train/$2" "$OUT_DIR" --part-mib 15 --only "$lo-$hi" ;;
  pack)
    pol=$2
    if [ -f "artifacts/train/$pol/train.json" ]; then
      src="artifacts/train/$pol/pretrained_model"; cp "artifacts/train/$pol/train.json" "$OUT_DIR/$pol.train.json"
      cp "artifacts/train/$pol/loss.csv" "$OUT_DIR/$pol.loss.csv"
    else
      src=$(ls -td artifacts/train/checkpoints/"$pol"/*/ 2>/dev/null | head -1)
      [ -n "$src" ] || { echo "pack: no checkpoint of $pol yet" >&2; exit 1; }
      ck=$($PY -c "import json,sys; print(json.load(open(sys.argv[1]))['dir'])" "$src/last.json") || exit 1
      cp "$src/$ck/history.csv" "$OUT_DIR/$pol.loss.csv"
    fi
    $PY -m edgeflow.reference.pack pack "$src" "$OUT_DIR" --name "$pol" --part-mib 15.9
    tr '\r' '\n' < "$L/logs/$pol.log" | grep -v "^\s*$" | tail -200 > "$OUT_DIR/$pol.log.txt" ;;
  *) sed -n 2,24p "$0"; exit 2 ;;
esac
