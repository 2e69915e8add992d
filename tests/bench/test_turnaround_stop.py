"""The turnaround bench stopped with SIGTERM still runs its clean-up (which stops the app it started)."""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench"

SCRIPT = f"""
import sys, time
sys.path.insert(0, {str(BENCH)!r})
import turnaround
turnaround.stop_on_sigterm()
try:
    print("ready", flush=True)
    time.sleep(60)
finally:
    print("cleaned up", flush=True)
"""


def test_sigterm_runs_the_clean_up() -> None:
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert "cleaned up" in out
    assert proc.returncode == 128 + signal.SIGTERM
