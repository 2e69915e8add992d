#!/usr/bin/env python3
"""Measure `make run`: seconds from the command until `GET /api/v1/envs` answers 200 (and the UI `/`),
then stop it the way a user does (SIGINT to its process group, like Ctrl-C) and check nothing is left.

    python3 scripts/time_make_run.py [--dir CHECKOUT] [--port 8799] [--timeout 1800]
Prints one JSON line: {"serve_s": ..., "ui_status": ..., "stop_s": ..., "exit_code": ..., "leftover": [...]}.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path


def get(url: str) -> int | None:
    try:
        with urllib.request.urlopen(url, timeout=2) as r:
            r.read()
            return r.status
    except Exception:
        return None


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--port", type=int, default=8799)
    ap.add_argument("--timeout", type=float, default=1800)
    ap.add_argument("--log", default=None, help="write make's output here")
    args = ap.parse_args()
    log = open(args.log, "w") if args.log else subprocess.DEVNULL
    base = f"http://127.0.0.1:{args.port}"
    t0 = time.time()
    proc = subprocess.Popen(["make", "run", f"PORT={args.port}"], cwd=args.dir, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    serve_s = None
    while time.time() - t0 < args.timeout and proc.poll() is None:
        if get(f"{base}/api/v1/envs") == 200:
            serve_s = round(time.time() - t0, 1)
            break
        time.sleep(0.25)
    ui = get(f"{base}/")
    time.sleep(1)
    t1 = time.time()
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal signals the whole foreground group
    try:
        rc = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        rc = "killed"
    stop_s = round(time.time() - t1, 1)
    time.sleep(1)
    left = subprocess.run(["pgrep", "-f", f"{args.dir}/.venv/bin/python"], capture_output=True, text=True)
    leftover = [p for p in left.stdout.split() if int(p) != os.getpid()]
    still = get(f"{base}/api/v1/envs")
    print(json.dumps({"serve_s": serve_s, "ui_status": ui, "stop_s": stop_s, "exit_code": rc,
                      "port_still_open": still is not None, "leftover": leftover}))
    return 0 if serve_s is not None and not leftover and still is None else 1


if __name__ == "__main__":
    sys.exit(main())
