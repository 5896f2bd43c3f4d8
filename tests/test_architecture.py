"""The numerical core stays pure: no clock, no I/O, no event loop, no logging set-up."""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "kinojgm_onboard"
CORE = sorted([*PKG.glob("mapping/*.py"), *PKG.glob("planning/*.py"), *PKG.glob("control/*.py"),
               *PKG.glob("estimation/*.py"), PKG / "service" / "supervisor.py",
               PKG / "link" / "commands.py", PKG / "model.py",
               PKG / "rotation.py", PKG / "frames.py", PKG / "telemetry" / "payloads.py",
               PKG / "recording" / "timesync.py", PKG / "recording" / "scene.py"])
FORBIDDEN = {"time", "asyncio", "socket", "threading", "subprocess", "zenoh", "pymavlink",
             "sitl"}


@pytest.mark.parametrize("path", CORE, ids=lambda p: str(p.relative_to(PKG)))
def test_core_module_imports_nothing_with_a_clock_or_io(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "basicConfig":
            pytest.fail(f"{path.name} configures logging")
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        for name in names:
            assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"


PLANT = [Path(__file__).resolve().parents[1] / "sitl" / name for name in
         ("physics.py", "rotorpy_backend.py", "vehicle.py", "autopilot.py", "config.py",
          "disturbance.py")]
THE_CONTROLLERS = {"kinojgm_onboard.model", "kinojgm_onboard.config", "kinojgm_onboard.control",
                   "kinojgm_onboard.estimation", "kinojgm_onboard.autonomy"}


@pytest.mark.parametrize("path", PLANT, ids=lambda p: p.name)
def test_the_plant_takes_nothing_of_the_controllers_model_or_parameters(path):
    """The plant is never the model: the SITL's physics, vehicle, autopilot and settings
    import none of the service's model, config, control or estimation code."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            assert not any(name == c or name.startswith(c + ".") for c in THE_CONTROLLERS), \
                f"{path.name} imports {name}"
