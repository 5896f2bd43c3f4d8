"""Config files: every key documented, bad values stop start-up with the key path."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from kinojgm_onboard.config import ServiceConfig, load_service_config
from kinojgm_onboard.settings import ConfigError, documented_keys, load_yaml
from sitl.config import SimConfig

ROOT = Path(__file__).resolve().parents[1]


def _flatten(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


@pytest.mark.parametrize("cls,path", [(ServiceConfig, "config/default.yaml"),
                                      (SimConfig, "config/sim.yaml")])
def test_shipped_file_documents_every_key_and_loads_to_the_defaults(cls, path):
    text = (ROOT / path).read_text()
    keys = set(_flatten(yaml.safe_load(text)))
    documented = documented_keys(cls)
    assert keys == {k for k, _ in documented}
    assert all(doc for _, doc in documented), "every setting needs a doc string"
    assert load_yaml(cls, ROOT / path) == cls()


def _write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text,key,expect", [
    ("vehicle:\n  mas_kg: 1.0\n", "vehicle.mas_kg", "unknown key"),
    ("vehicle:\n  mass_kg: heavy\n", "vehicle.mass_kg", "expected a number"),
    ("vehicle:\n  mass_kg: -1\n", "vehicle.mass_kg", "expected a value in"),
    ("vehicle:\n  inertia_kgm2: [1, 2]\n", "vehicle.inertia_kgm2", "got 2 items"),
    ("vehicle:\n  rotor_thrust_max_N: 1.0\n", "vehicle", "cannot lift"),
    ("mapping:\n  ceiling_m: 0.5\n", "mapping", "less than 1 m above"),
    ("vehicle_name: 3\n", "vehicle_name", "expected a string"),
    ("vehicle: 5\n", "vehicle", "expected a mapping"),
])
def test_bad_values_name_the_file_and_key(tmp_path, text, key, expect):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_service_config(path)
    assert info.value.key_path == key
    assert str(path) in str(info.value) and expect in str(info.value)


def test_bool_is_not_a_number_and_nan_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="physics.rate_hz"):
        load_yaml(SimConfig, _write(tmp_path, "physics:\n  rate_hz: true\n"))
    with pytest.raises(ConfigError, match="finite"):
        load_yaml(SimConfig, _write(tmp_path, "physics:\n  rate_hz: .nan\n"))


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_service_config(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_service_config(_write(tmp_path, "vehicle: [1,\n"))


def test_check_config_cli_exit_codes(tmp_path, sitl_config):
    ok = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "check-config",
                         str(sitl_config)], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    # the shipped file names secrets a user makes first: without them it cannot fly
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "sitl.yaml").write_text(sitl_config.read_text())
    (bare / "gp_sitl.npz").symlink_to(sitl_config.parent / "gp_sitl.npz")
    missing = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "check-config",
                              str(bare / "sitl.yaml")], capture_output=True, text=True,
                             timeout=60)
    assert missing.returncode == 2
    assert "link.signing_key_file" in missing.stderr and "zenoh.users_file" in missing.stderr
    # the defaults alone cannot fly gp_mpc: check-config says so, as run would
    unflyable = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "check-config",
                                str(ROOT / "config/default.yaml")], capture_output=True,
                               text=True, timeout=60)
    assert unflyable.returncode == 2 and "mission.gp_model_file" in unflyable.stderr
    bad = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "check-config",
                          str(_write(tmp_path, "vehicle:\n  mass_kg: x\n"))],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "vehicle.mass_kg" in bad.stderr


def test_the_cli_says_its_version():
    import tomllib
    res = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "--version"],
                         capture_output=True, text=True, timeout=60)
    want = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert res.returncode == 0 and res.stdout.strip() == f"kinojgm-onboard {want}"


def test_check_config_warns_when_the_recording_cannot_be_written(tmp_path):
    """Without a recording the service still flies: a warning naming the key, not an
    error; the shipped default (systemd's StateDirectory) draws none."""
    import dataclasses

    from kinojgm_onboard.config import RecordingSettings
    from kinojgm_onboard.preflight import preflight
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory\n")
    cfg = dataclasses.replace(ServiceConfig(), recording=RecordingSettings(
        dir=str(blocker / "recordings"), max_file_mb=500.0, max_total_mb=600.0))
    found = {f.key_path: f for f in preflight(cfg, tmp_path, environ={})}
    assert not found["recording.dir"].fatal
    assert "cannot be written" in found["recording.dir"].message
    assert not found["recording.max_total_mb"].fatal
    state = tmp_path / "state"
    state.mkdir()
    quiet = preflight(ServiceConfig(), tmp_path, environ={"STATE_DIRECTORY": str(state)})
    assert not [f for f in quiet if f.key_path.startswith("recording.")]
