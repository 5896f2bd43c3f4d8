"""sitl/run.py, the README's flight command, flies and reports (short hover)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_loopback_flight_script_succeeds_and_writes_its_outputs(tmp_path):
    out_json, out_png = tmp_path / "run.json", tmp_path / "flight.png"
    proc = subprocess.run([sys.executable, str(ROOT / "sitl" / "run.py"), "--obstacles", "149",
                           "--hover-s", "2", "--json", str(out_json), "--plot", str(out_png)],
                          capture_output=True, text=True, timeout=90, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads(out_json.read_text())
    assert summary["success"] and summary["landed"]
    assert summary["hover_height_error_max_m"] < 0.3
    assert summary["min_clearance_m"] > 0
    assert out_png.stat().st_size > 10_000
