"""The vehicle-mismatch benchmark: its shipped cells are real SITL configs that differ
from the service's vehicle, a bad cell says where, and a flight on one is scored."""

import numpy as np
import pytest

from kinojgm_onboard.bench.flights import flight
from kinojgm_onboard.bench.vehicles import ROOT, load_cells, summarise
from kinojgm_onboard.config import ServiceConfig
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.settings import ConfigError
from sitl.physics import sim_airframe


def test_every_shipped_cell_is_a_vehicle_the_service_is_not_told():
    """Each cell is its own SITL config (no two alike), and none is the vehicle the
    service's default config describes (inertia, mass and hover thrust all as told)."""
    cells = load_cells(str(ROOT / "config" / "vehicles.yaml"))
    told = ServiceConfig().vehicle
    assert len(cells) >= 12 and len(set(cells.values())) == len(cells)
    for name, cfg in cells.items():
        if cfg.physics.backend == "rotorpy":
            continue                       # RotorPy's own airframe files
        airframe = sim_airframe(cfg.vehicle, cfg.physics)
        as_told = (tuple(airframe.inertia_kgm2) == tuple(told.inertia_kgm2) and
                   airframe.mass_kg == told.mass_kg and
                   airframe.hover_thrust == pytest.approx(told.hover_thrust, abs=0.01))
        assert not as_told, name
    assert {c.physics.rotorpy_airframe for c in cells.values()
            if c.physics.backend == "rotorpy"} == {"px4_sihsim_quadx", "hummingbird"}


def test_a_bad_cell_names_its_key(tmp_path):
    bad = tmp_path / "v.yaml"
    bad.write_text("heavy:\n  vehicle: {mass_kgs: 2.0}\n")
    with pytest.raises(ConfigError, match=r"heavy\.vehicle\.mass_kgs"):
        load_cells(str(bad))


def test_a_flight_on_a_cell_is_scored_clean_or_not():
    """One short flight on the x5-inertia cell through a sparse forest: it records the
    tilt and ground contacts the summary scores."""
    cells = load_cells(str(ROOT / "config" / "vehicles.yaml"))
    r = flight("KinoJGM", (0.0, 2.0, 0.0), 30, 7, np.array([-10.0, 0.0, 1.0]),
               np.array([-2.0, 0.0, 1.0]), GPResidual.load(ROOT / "config" / "gp_sitl.npz"),
               30.0, 0.2, vehicle=cells["inertia x5"])
    assert r["success"] and r["ground_contacts"] == 0
    assert 0.0 < r["max_tilt_deg"] < 45.0
    s = summarise([r, {**r, "success": False, "max_tilt_deg": 60.0}])
    assert s["clean_rate"] == 0.5 and s["max_tilt_deg"] == 60.0 and not s["meets_targets"]


def test_the_prepared_rhythm_flies_the_service_s_split_of_the_mpc():
    """bench vehicles --rhythm prepared: after each tick the next one's QP is prepared, as
    the service does, and most ticks then only solve it; the flight still arrives clean.
    The default rhythm builds each tick's QP at once. A rhythm it does not know is refused."""
    cells = load_cells(str(ROOT / "config" / "vehicles.yaml"))
    gp = GPResidual.load(ROOT / "config" / "gp_sitl.npz")
    case = ("KinoJGM", (0.0, 2.0, 0.0), 30, 7, np.array([-10.0, 0.0, 1.0]),
            np.array([-2.0, 0.0, 1.0]), gp, 30.0, 0.2)
    prepared = flight(*case, vehicle=cells["rotorpy px4_sihsim_quadx"], rhythm="prepared")
    assert prepared["success"]
    assert prepared["prepared_ticks"] > 0.8 * prepared["ticks"]
    at_once = flight(*case, vehicle=cells["rotorpy px4_sihsim_quadx"])
    assert at_once["success"] and at_once["prepared_ticks"] == 0
    with pytest.raises(ValueError, match="rhythm"):
        flight(*case, rhythm="eventually")


def test_a_flight_starts_from_the_fc_s_hover_thrust_as_the_service_does():
    """The service takes the FC's MPC_THR_HOVER as its first guess at link up, after its
    warm-up; the bench flights do too. A bench that started RotorPy's Hummingbird (hover
    0.098) from vehicle:'s 0.49 commanded it a least thrust of 0.12 it could not descend
    under, and lost 4 of 5 flights (docs/notes.md)."""
    cells = load_cells(str(ROOT / "config" / "vehicles.yaml"))
    cell = cells["rotorpy hummingbird"]
    r = flight("KinoJGM", (0.0, 2.0, 0.0), 30, 7, np.array([-10.0, 0.0, 1.0]),
               np.array([-2.0, 0.0, 1.0]), GPResidual.load(ROOT / "config" / "gp_sitl.npz"),
               0.3, 0.2, vehicle=cell)
    fc_guess = 0.0978 * (1.0 + cell.autopilot.hover_thrust_error)   # RotorPy's, and its error
    assert r["hover_thrust_start"] == pytest.approx(fc_guess, abs=0.002)
    assert ServiceConfig().vehicle.hover_thrust > 4 * r["hover_thrust_start"]
