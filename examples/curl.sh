#!/usr/bin/env bash
# The REST API with curl. Start the server first:
#   PIEZO_LAB_TOKEN=my-secret-token piezo-lab serve
# then run this script (same token in the environment).
set -euo pipefail
BASE=${BASE:-http://127.0.0.1:8080}
T=${PIEZO_LAB_TOKEN:?set PIEZO_LAB_TOKEN}
H="Authorization: Bearer $T"

curl -s "$BASE/api/health"; echo
# A closed-loop step of 23 µm with the paper's NR-IMC:
ID=$(curl -s -H "$H" -H 'content-type: application/json' \
  -d '{"kind":"step","loop":"closed","amplitude":23.0,"duration_s":0.1}' \
  "$BASE/api/experiments" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
echo "queued $ID"
until curl -s -H "$H" "$BASE/api/experiments/$ID" | grep -q '"state":"done"'; do sleep 0.2; done
curl -s -H "$H" "$BASE/api/experiments/$ID" | python3 -m json.tool | head -30
curl -s -H "$H" -o step.csv "$BASE/api/experiments/$ID/data.csv"
curl -s -H "$H" -o step.svg "$BASE/api/experiments/$ID/figure.svg"
curl -s -H "$H" -o step.png "$BASE/api/experiments/$ID/figure.png"
# A refused spec names its field (400):
curl -s -H "$H" -H 'content-type: application/json' -d '{"kind":"step","loop":"open","amplitude":1e6}' "$BASE/api/experiments"; echo
# Emergency stop, then reset:
curl -s -X POST -H "$H" "$BASE/api/stop"; echo
curl -s -X POST -H "$H" "$BASE/api/reset"; echo
