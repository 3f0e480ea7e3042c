#!/usr/bin/env bash
# Download, here, the wheels the leased GPU image lacks for train@act / train@diffusion, pinned to
# requirements/host.lock, into .whl/train (one carried folder, ~59 MiB: fits one device call).
# The image (seen 2026-12-15) already has torch 2.11, torchvision, numpy, cv2, pyarrow, safetensors,
# huggingface_hub, PIL, tqdm, yaml, imageio, fsspec; it lacks lerobot, datasets, av and diffusers.
#   bash scripts/gpu/wheels.sh && echo /.whl/ >> .git/info/exclude
# then, on the device: bash scripts/gpu/lease.sh install .whl/train
set -euo pipefail
cd "$(dirname "$0")/../.."
PKGS="lerobot draccus mergedeep toml gymnasium farama-notifications termcolor
datasets av dill multiprocess diffusers importlib-metadata"
pins=()
for p in $PKGS; do
  v=$(grep -i "^${p}==" requirements/host.lock | head -1) || { echo "wheels: $p is not in requirements/host.lock" >&2; exit 1; }
  pins+=("$v")
done
mkdir -p .whl/train
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_24_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 -d .whl/train "${pins[@]}"
du -sh .whl/train
