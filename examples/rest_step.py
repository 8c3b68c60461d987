#!/usr/bin/env python3
"""Run an experiment over REST and plot its recording.

    PIEZO_LAB_TOKEN=my-secret-token piezo-lab serve      # in another terminal
    PIEZO_LAB_TOKEN=my-secret-token python3 examples/rest_step.py

Needs `requests`; plots with matplotlib when it is installed (else prints the metrics).
"""
import csv, io, os, sys, time
import requests

BASE = os.environ.get("BASE", "http://127.0.0.1:8080")
S = requests.Session()
S.headers["Authorization"] = "Bearer " + os.environ["PIEZO_LAB_TOKEN"]

spec = {"kind": "step", "loop": "closed", "amplitude": 23.0, "duration_s": 0.1}
r = S.post(f"{BASE}/api/experiments", json=spec)
if r.status_code != 202:
    sys.exit(f"refused ({r.status_code}): {r.json()['error']}")
eid = r.json()["id"]
for _ in range(600):  # at most a minute
    res = S.get(f"{BASE}/api/experiments/{eid}").json()
    if res["state"] in ("done", "failed", "cancelled"):
        break
    time.sleep(0.1)
if res["state"] != "done":
    sys.exit(f"{res['state']}: {res['error']}")
print({k: round(v, 5) for k, v in res["metrics"].items()})

rows = list(csv.DictReader(io.StringIO(S.get(f"{BASE}/api/experiments/{eid}/data.csv").text)))
t = [float(x["t_s"]) for x in rows]
y = [float(x["y_um"]) for x in rows]
yr = [float(x["yr_um"]) if x["yr_um"] else float("nan") for x in rows]
try:
    import matplotlib.pyplot as plt
except ImportError:
    print(f"{len(rows)} samples; install matplotlib to plot them")
    sys.exit(0)
plt.plot(t, yr, "--", label="yr (µm)")
plt.plot(t, y, label="y (µm)")
plt.xlabel("t (s)"); plt.ylabel("µm"); plt.legend(); plt.title(f"step {eid[:8]}")
plt.savefig("step.png", dpi=120)
print("wrote step.png")
