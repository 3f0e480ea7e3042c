#!/usr/bin/env bash
# Screenshot the MLflow UI's runs page of the pipeline experiment with a headless browser.
#   bash scripts/mlflow_screenshot.sh OUT.png [PAGE]
# PAGE (default "runs") is appended to #/experiments/<id>/ — e.g. "models"; "registry" shows the
# registered engine. Needs Debian's headless Chromium: apt-get install chromium-headless-shell
# (playwright's own browser builds cannot be downloaded here). Uses mlflow.db at the repo root
# (MLFLOW_TRACKING_URI overrides), serves it on a free loopback port, and stops the server after.
set -euo pipefail
out=${1:?usage: mlflow_screenshot.sh OUT.png [PAGE]}
page=${2:-runs}
root=$(cd "$(dirname "$0")/.." && pwd)
py=$root/.venv/bin/python
uri=${MLFLOW_TRACKING_URI:-sqlite:///$root/mlflow.db}
browser=$(command -v chromium-headless-shell || command -v chromium || true)
[ -n "$browser" ] || { echo "mlflow_screenshot: no headless Chromium; fix: apt-get install chromium-headless-shell" >&2; exit 2; }
port=$($py -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
exp=$(cd "$root" && MLFLOW_TRACKING_URI=$uri $py -c 'from edgeflow.tracking.run import runs_link; print(runs_link("x").split("/")[3])')
log=$(mktemp)
"$root/.venv/bin/mlflow" server --backend-store-uri "$uri" --host 127.0.0.1 --port "$port" --workers 1 >"$log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null; pkill -P $server 2>/dev/null || true; rm -f "$log"' EXIT
for _ in $(seq "${MLFLOW_UI_WAIT_S:-300}"); do curl -sf "http://127.0.0.1:$port/health" >/dev/null && break; sleep 1; done
if [ "$page" = registry ]; then
  url="http://127.0.0.1:$port/#/models/edgeflow-engine?workflowType=machine_learning"
else
  url="http://127.0.0.1:$port/#/experiments/$exp/$page?workflowType=machine_learning"
fi
"$browser" --no-sandbox --disable-gpu --hide-scrollbars --window-size=1800,1000 \
  --virtual-time-budget=60000 --timeout=240000 --screenshot="$out" "$url" 2>/dev/null
echo "$url -> $out"
