#!/usr/bin/env bash
# Browser end-to-end tests: starts `intervene serve`, runs e2e.mjs and then e2e-researcher.mjs in
# headless Chromium, stops the server.
#   INTERVENE_BIN      the program (default: target/release/intervene under the repository root)
#   PORT               the port to serve on (default 8765)
#   SCREENSHOT         where e2e.mjs saves its screenshot (default tests/browser/dashboard.png)
#   README_SCREENSHOT  if set, where e2e-researcher.mjs saves the README's picture (docs/dashboard.png)
set -u
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
bin="${INTERVENE_BIN:-$root/target/release/intervene}"
port="${PORT:-8765}"
url="http://127.0.0.1:$port"

if [ ! -x "$bin" ]; then
  echo "run.sh: no server program at $bin (build it: cargo build --release -p intervene-cli)" >&2
  exit 2
fi
if [ ! -x /usr/bin/chromium ] && [ -z "${CHROMIUM:-}" ]; then
  echo "run.sh: no /usr/bin/chromium (apt-get install -y chromium)" >&2
  exit 2
fi
if [ ! -d "$here/node_modules/playwright-core" ]; then
  (cd "$here" && npm ci --no-audit --no-fund) || { echo "run.sh: npm ci failed" >&2; exit 2; }
fi

log="$(mktemp -t intervene-serve.XXXXXX.log)"
(cd "$root" && exec "$bin" serve --port "$port") >"$log" 2>&1 &
server=$!
cleanup() {
  if kill -0 "$server" 2>/dev/null; then
    kill "$server" 2>/dev/null
    wait "$server" 2>/dev/null
  fi
}
trap cleanup EXIT

ready=""
for _ in $(seq 1 150); do
  if ! kill -0 "$server" 2>/dev/null; then
    echo "run.sh: the server exited before it was ready; its output:" >&2
    cat "$log" >&2
    exit 1
  fi
  if [ "$(curl -fsS --max-time 2 "$url/api/health" 2>/dev/null)" = "ok" ]; then
    ready=1
    break
  fi
  sleep 0.2
done
if [ -z "$ready" ]; then
  echo "run.sh: $url/api/health did not answer ok within 30 s; server output:" >&2
  cat "$log" >&2
  exit 1
fi

INTERVENE_URL="$url" node "$here/e2e.mjs"
status=$?
if [ "$status" -eq 0 ]; then
  INTERVENE_URL="$url" node "$here/e2e-researcher.mjs"
  status=$?
fi
if [ "$status" -ne 0 ]; then
  echo "run.sh: the browser test failed; the server's output:" >&2
  tail -n 40 "$log" >&2
fi
exit "$status"
