"""sitl/run.py, the README's flight command: SITL and service processes over UDP fly a goal
through a forest in wind; the script prints, plots and writes the issue's JSON keys."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from loopback_cases import OBSTACLES, SEED, check_flight, short_goal

ROOT = Path(__file__).resolve().parents[1]


def test_the_loopback_flight_script_reaches_its_goal_and_reports(tmp_path):
    out_json, out_png = tmp_path / "run.json", tmp_path / "flight.png"
    goal = ",".join(str(c) for c in short_goal())
    proc = subprocess.run([sys.executable, str(ROOT / "sitl" / "run.py"), "--obstacles",
                           str(OBSTACLES), "--seed", str(SEED), "--wind", "0,2,0",
                           f"--goal={goal}", "--timeout", "45", "--json", str(out_json), "--plot",
                           str(out_png)],
                          capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads(out_json.read_text())
    check_flight(summary)
    for key in ("success", "flight_time_s", "mean_error_m", "max_error_m", "min_clearance_m",
                "setpoint_jitter_p99_ms", "latency_p99_ms", "cpu_percent"):
        assert summary[key] is not None, key
    assert summary["machine"] and summary["commit"]
    assert "latency_p99_ms" in proc.stdout and out_png.stat().st_size > 10_000


def test_set_flags_become_nested_settings_merged_into_the_flights_config():
    from sitl.run import _merge, _settings_from
    extra = _settings_from(["planning.search.max_vel_mps=2", "mpc.model=nmpc",
                            "zenoh.listen=[tcp/127.0.0.1:7447]"])
    base = {"planning": {"search": {"margin_m": 0.2}}, "mpc": {"model": "gp_mpc",
                                                                "solver_build": "startup"}}
    _merge(base, extra)
    assert base == {"planning": {"search": {"margin_m": 0.2, "max_vel_mps": 2}},
                    "mpc": {"model": "nmpc", "solver_build": "startup"},
                    "zenoh": {"listen": ["tcp/127.0.0.1:7447"]}}
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        _settings_from(["no-equals-sign"])
