"""`kinojgm-onboard plot FILE.mcap`: one PNG that answers the questions after a flight.

Where it flew against where it was told to (x, y, z and the reference), its speed from
the state estimate (not differenced positions), attitude and the commanded body rates,
thrust, the tracking error, and the service's failsafes and warnings as marks on every
panel; a top view with the routes it planned and what it saw (the prior map's pillars,
the depth returns). Times are the recording's log times: the flight controller's clock
(TIMESYNC), as in its ULog.
"""

from __future__ import annotations

import io
from logging import ERROR, WARNING
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from kinojgm_onboard.recording.journal import unpack
from kinojgm_onboard.recording.recorder import iter_json, read_attachment
from kinojgm_onboard.rotation import euler_zyx_from_quat

MAX_MAP_POINTS = 20_000          # depth returns drawn in the top view (a random subset)


@dataclass
class FlightRecord:
    """The arrays a plot needs, read from a recording (times: log time, s)."""

    t_s: np.ndarray                     # (n,) tick times
    x: np.ndarray                       # (n, 13) the state each tick flew on
    ref: np.ndarray                     # (n, 13) the reference (NaN where none)
    thrust: np.ndarray                  # (n,)
    w_cmd_B_radps: np.ndarray           # (n, 3)
    status: list                        # (n,) MPC status
    events: list = field(default_factory=list)      # (t_s, level, text): failsafes, warnings
    routes: list = field(default_factory=list)      # (m, 3) global routes
    boxes: Optional[np.ndarray] = None  # prior map (k, 6)
    points: Optional[np.ndarray] = None     # depth returns seen (p, 3)


def read_flight(paths: Sequence[str | Path]) -> FlightRecord:
    ticks, outputs, routes, clouds = [], [], [], []
    for p in paths:
        for topic, t_ns, e in iter_json(p, ["/kinojgm/core", "/kinojgm/telemetry/route/global"]):
            if topic != "/kinojgm/core":
                routes.append(np.asarray(e["p_W_m"], float))
                continue
            if e["call"] == "control":
                ticks.append((t_ns * 1e-9, unpack(e["args"])))
            elif e["call"] == "output":
                outputs.append(unpack(e["args"]))
            elif e["call"] == "depth_frame" and e["args"]["points_W_m"] is not None:
                clouds.append(unpack(e["args"]["points_W_m"]))
    n = min(len(ticks), len(outputs))
    events = [(t_ns * 1e-9, e["level"], e["text"]) for p in paths
              for _, t_ns, e in iter_json(p, ["/kinojgm/log"])
              if e["level"] >= WARNING or "failsafe" in e["text"]]
    nan13 = np.full(13, np.nan)
    boxes = None
    prior = read_attachment(paths[0], "prior_map.npz")
    if prior is not None:
        with np.load(io.BytesIO(prior)) as data:
            boxes = np.asarray(data["boxes"], float)
    points = np.concatenate(clouds) if clouds else None
    if points is not None and len(points) > MAX_MAP_POINTS:
        points = points[np.random.default_rng(0).choice(len(points), MAX_MAP_POINTS, False)]
    return FlightRecord(
        t_s=np.array([t for t, _ in ticks[:n]]),
        x=np.array([a["x"] for _, a in ticks[:n]]).reshape(-1, 13),
        ref=np.array([o["reference"] if o.get("reference") is not None else nan13
                      for o in outputs[:n]]).reshape(-1, 13),
        thrust=np.array([o["thrust"] for o in outputs[:n]], float),
        w_cmd_B_radps=np.array([o["w_B_radps"] for o in outputs[:n]]).reshape(-1, 3),
        status=[o["mpc_status"] for o in outputs[:n]], events=events, routes=routes,
        boxes=boxes, points=points)


def plot_flight(paths: Sequence[str | Path], out: str | Path) -> Path:
    """Write the PNG (needs matplotlib: pip install '.[plot]')."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    rec = read_flight(paths)
    if not len(rec.t_s):
        raise ValueError("the recording has no control ticks (the service never flew)")
    t = rec.t_s
    fig = plt.figure(figsize=(15, 11))
    grid = fig.add_gridspec(4, 3, width_ratios=[1, 1, 1.15])
    ax_pos = fig.add_subplot(grid[0, 0:2])
    ax_speed = fig.add_subplot(grid[1, 0:2], sharex=ax_pos)
    ax_att = fig.add_subplot(grid[2, 0], sharex=ax_pos)
    ax_rate = fig.add_subplot(grid[2, 1], sharex=ax_pos)
    ax_thrust = fig.add_subplot(grid[3, 0], sharex=ax_pos)
    ax_err = fig.add_subplot(grid[3, 1], sharex=ax_pos)
    ax_map = fig.add_subplot(grid[0:4, 2])
    for i, (axis, color) in enumerate(zip("xyz", ("tab:blue", "tab:orange", "tab:green"))):
        ax_pos.plot(t, rec.x[:, i], color=color, label=f"{axis}")
        ax_pos.plot(t, rec.ref[:, i], color=color, ls="--", lw=0.9, label=f"{axis} reference")
    ax_pos.set(ylabel="position ENU [m]", title="position and its reference")
    ax_pos.legend(ncol=6, fontsize=7, loc="upper left")
    ax_speed.plot(t, np.linalg.norm(rec.x[:, 3:6], axis=1), label="speed (estimate)")
    ax_speed.plot(t, np.linalg.norm(rec.ref[:, 3:6], axis=1), "--", label="reference")
    ax_speed.set(ylabel="speed [m/s]")
    ax_speed.legend(fontsize=8)
    eul = np.degrees(np.array([euler_zyx_from_quat(q) for q in rec.x[:, 6:10]]))
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax_att.plot(t, eul[:, i], label=name)
    ax_att.set(ylabel="attitude [deg]")
    ax_att.legend(fontsize=7)
    for i, name in enumerate(("x", "y", "z")):
        ax_rate.plot(t, rec.w_cmd_B_radps[:, i], lw=0.8, label=f"w_{name} command")
    ax_rate.set(ylabel="body rates [rad/s]")
    ax_rate.legend(fontsize=7)
    ax_thrust.plot(t, rec.thrust, color="k", lw=0.9)
    bad = np.array([s != "ok" for s in rec.status])
    if bad.any():
        ax_thrust.plot(t[bad], rec.thrust[bad], "rx", ms=4, label="MPC not ok")
        ax_thrust.legend(fontsize=7)
    ax_thrust.set(ylabel="thrust (0..1)", xlabel="FC time [s]")
    err = np.linalg.norm(rec.x[:, 0:3] - rec.ref[:, 0:3], axis=1)
    ax_err.plot(t, err, color="tab:red")
    ax_err.set(ylabel="tracking error [m]", xlabel="FC time [s]",
               title=f"mean {np.nanmean(err):.3f} m, max {np.nanmax(err):.3f} m"
               if np.isfinite(err).any() else "no reference")
    for ax in (ax_pos, ax_speed, ax_att, ax_rate, ax_thrust, ax_err):
        ax.grid(True, lw=0.4)
        for te, level, text in rec.events:
            ax.axvline(te, color="red" if level >= ERROR else "orange", lw=0.8, alpha=0.7)
    for te, level, text in rec.events[:12]:
        ax_pos.annotate(text[:40], (te, ax_pos.get_ylim()[1]), rotation=90, fontsize=6,
                        va="top", ha="right", color="red" if level >= ERROR else "darkorange")
    if rec.boxes is not None:
        for b in rec.boxes:
            ax_map.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6"))
    if rec.points is not None:
        ax_map.plot(rec.points[:, 0], rec.points[:, 1], ",", color="0.4", alpha=0.5)
    for i, r in enumerate(rec.routes):
        ax_map.plot(r[:, 0], r[:, 1], color="tab:orange", lw=0.8, alpha=0.6,
                    label="global routes" if i == 0 else None)
    ax_map.plot(rec.x[:, 0], rec.x[:, 1], "b-", lw=1.5, label="flown")
    ax_map.plot(*rec.x[0, 0:2], "go", label="first tick")
    ax_map.set(aspect="equal", xlabel="x east [m]", ylabel="y north [m]",
               title="top view: what the service saw and planned")
    ax_map.legend(fontsize=8, loc="upper right")
    fig.suptitle(f"{Path(paths[0]).name}: {len(t)} ticks, {t[-1] - t[0]:.1f} s, "
                 f"{len(rec.events)} failsafe events and warnings (marked)")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
