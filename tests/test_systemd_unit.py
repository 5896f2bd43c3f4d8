"""The shipped unit runs the real CLI under systemd's notify protocol, hardened."""

import configparser
import shlex
from pathlib import Path

from kinojgm_onboard import cli

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "kinojgm-onboard.service"


def test_the_unit_is_a_hardened_notify_service_running_the_cli(capsys, sitl_config):
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read_string(UNIT.read_text())
    svc = unit["Service"]
    assert svc["Type"] == "notify" and int(svc["WatchdogSec"]) >= 1
    assert svc["Restart"] == "on-failure" and svc["RestartPreventExitStatus"] == "2"
    for key, value in (("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"),
                       ("DevicePolicy", "closed")):
        assert svc[key] == value
    assert "dialout" in svc["SupplementaryGroups"] and svc["StateDirectory"]
    assert "DeviceAllow" in svc and "NUMBA_CACHE_DIR" in UNIT.read_text()
    # issue 16's hardening (systemd-analyze security --offline: 7.1 before, 1.8 after)
    for key in ("CapabilityBoundingSet", "RestrictNamespaces", "ProtectClock",
                "ProtectKernelLogs", "ProtectProc", "SystemCallFilter", "MemoryMax",
                "TasksMax"):
        assert key in svc, key
    assert svc["UMask"] == "0077" and svc["CapabilityBoundingSet"] == ""
    assert "MemoryDenyWriteExecute" not in svc and "numba" in UNIT.read_text()
    # ExecStart is a command line the CLI accepts
    argv = shlex.split(svc["ExecStart"])
    assert argv[0].endswith("kinojgm-onboard") and argv[1:3] == ["run", "--config"]
    pre = [shlex.split(line.split("=", 1)[1]) for line in UNIT.read_text().splitlines()
           if line.startswith("ExecStartPre=")]
    assert [p[1:] for p in pre] == [["check-config", argv[3]],
                                    ["build-solver", "--config", argv[3]]]
    assert "KINOJGM_CACHE_DIR" in UNIT.read_text()
    # a machine without a C compiler still starts the service (it flies interpreted)
    assert pre[1][0].startswith("-/") and not pre[0][0].startswith("-")
    assert cli.main(["check-config", str(sitl_config)]) == 0
    assert "OK" in capsys.readouterr().out


def test_build_solver_prepares_the_configured_controller_and_search(capsys):
    config = Path(__file__).resolve().parents[1] / "config" / "sitl.yaml"
    assert cli.main(["build-solver", "--config", str(config)]) == 0
    out = capsys.readouterr().out      # the session's fixture compiled it: found in the cache
    assert "MPC (gp_mpc, hpipm) found compiled in" in out and "search compiled" in out


def test_every_shipped_vehicle_config_loads_and_says_what_it_is_for():
    from kinojgm_onboard.config import load_service_config
    root = Path(__file__).resolve().parents[1] / "config"
    px4 = load_service_config(root / "px4.yaml")
    ardu = load_service_config(root / "ardupilot.yaml")
    sitl = load_service_config(root / "sitl.yaml")
    assert px4.link.autopilot == "px4" and px4.link.url.startswith("serial:")
    assert ardu.link.autopilot == "ardupilot"
    assert (root / sitl.mission.gp_model_file).exists()


def test_under_systemd_log_lines_carry_journald_priorities():
    import io
    import logging

    handler = cli._configure_logging("INFO", {"JOURNAL_STREAM": "8:1234"})
    out = io.StringIO()
    handler.setStream(out)
    log = logging.getLogger("kinojgm")
    log.warning("link lost")
    log.info("flight controller link up")
    assert out.getvalue().splitlines() == ["<4>kinojgm: link lost",
                                           "<6>kinojgm: flight controller link up"]
    cli._configure_logging("WARNING", {})
