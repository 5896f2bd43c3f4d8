"""What `run` needs beyond a well-typed config, checked before anything flies, pure but for
reading the files the config names. `check-config` and `run` both use it, so a config
that passes check-config does not fail at start."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinojgm_onboard.config import ServiceConfig

FC_HEARTBEAT_PERIOD_S = 0.5        # the service asks for the FC's HEARTBEAT at 2 Hz


@dataclass(frozen=True)
class Finding:
    key_path: str        # e.g. "link.signing_key_file"
    message: str
    fatal: bool          # False: a warning (it runs, but not as one would want)


def preflight(cfg: ServiceConfig, config_dir: Path, environ=os.environ) -> list[Finding]:
    """Every problem run would meet, fatal ones first (environ: systemd's STATE_DIRECTORY
    places the default recording directory)."""
    from kinojgm_onboard.link.codec import load_signing_key
    from kinojgm_onboard.link.transport import parse_address, parse_url

    out: list[Finding] = []

    def path(name: str) -> Path:
        p = Path(name)
        return p if p.is_absolute() else config_dir / p

    link = cfg.link
    try:
        url = parse_url(link.url)
    except ValueError as exc:
        out.append(Finding("link.url", str(exc), True))
        url = None
    if link.fc_address:
        try:
            parse_address(link.fc_address)
        except ValueError as exc:
            out.append(Finding("link.fc_address", str(exc), True))
        if url is not None and url.kind != "udpin":
            out.append(Finding("link.fc_address", "only a udpin link pins an address", False))
    if link.signing_key_file:
        try:
            load_signing_key(str(path(link.signing_key_file)))
        except ValueError as exc:
            out.append(Finding("link.signing_key_file", str(exc), True))
    elif link.authority == "allow_list":
        out.append(Finding("link.authority", "allow_list without a signing key: anyone on "
                           "the link can send goals and LAND", False))
    else:
        out.append(Finding("link.signing_key_file", "no key: goals and commands over MAVLink "
                           "are refused (kinojgm-onboard keygen writes one)", False))
    if link.heartbeat_timeout_s <= 2 * FC_HEARTBEAT_PERIOD_S:
        out.append(Finding("link.heartbeat_timeout_s", f"{link.heartbeat_timeout_s:g} s is not "
                           f"above two heartbeat periods ({2 * FC_HEARTBEAT_PERIOD_S:g} s): one "
                           "late HEARTBEAT would count as a lost link", True))
    m = cfg.mapping
    if m.prior_file:
        try:
            with np.load(path(m.prior_file)) as data:
                boxes = np.asarray(data["boxes"], float)
            if boxes.ndim != 2 or boxes.shape[1] != 6:
                raise ValueError(f"boxes of shape {boxes.shape}, expected (n, 6)")
        except (OSError, KeyError, ValueError) as exc:
            out.append(Finding("mapping.prior_file", f"{path(m.prior_file)}: {exc}", True))
    if cfg.mpc.model == "gp_mpc":
        if not cfg.mission.gp_model_file:
            out.append(Finding("mission.gp_model_file", "mpc.model is gp_mpc but no GP file is "
                               "set (kinojgm-onboard train-gp, or mpc.model: nmpc)", True))
        elif not path(cfg.mission.gp_model_file).is_file():
            out.append(Finding("mission.gp_model_file",
                               f"{path(cfg.mission.gp_model_file)} does not exist", True))
    margin = cfg.failsafe.geofence_margin_m
    size = np.asarray(m.size_m, float)
    if np.any(size[0:2] - 2 * margin < 1.0) or size[2] - margin < cfg.mission.takeoff_height_m:
        out.append(Finding("failsafe.geofence_margin_m", f"a margin of {margin:g} m leaves no "
                           f"area to fly in a {m.size_m} m mission area", True))
    z = cfg.zenoh
    if z.enabled and z.users_file:
        from kinojgm_onboard.telemetry.zenoh_session import read_users
        try:
            users = read_users(str(path(z.users_file)))
            if z.user not in users:
                out.append(Finding("zenoh.users_file", f"no line for zenoh.user {z.user!r}",
                                   True))
        except ValueError as exc:
            out.append(Finding("zenoh.users_file", str(exc), True))
    elif z.enabled and z.unauthenticated_inputs:
        out.append(Finding("zenoh.unauthenticated_inputs", "any zenoh peer can send goals, "
                           "LAND, obstacles and forces", False))
    out += _recording(cfg, config_dir, environ)
    return sorted(out, key=lambda f: not f.fatal)


def _recording(cfg: ServiceConfig, config_dir: Path, environ) -> list[Finding]:
    """Warnings only: without a recording the service still flies."""
    from kinojgm_onboard.recording.recorder import default_directory
    rc = cfg.recording
    if not rc.enabled:
        return []
    out = []
    directory = default_directory(rc.dir, config_dir, environ).absolute()
    existing = next((d for d in (directory, *directory.parents) if d.exists()), None)
    if existing is None or not existing.is_dir() or not os.access(existing, os.W_OK):
        out.append(Finding("recording.dir", f"{directory} cannot be written: the service "
                           "will fly without a recording", False))
    if rc.max_total_mb < 2 * rc.max_file_mb:
        out.append(Finding("recording.max_total_mb", f"{rc.max_total_mb:g} MB keeps less "
                           f"than two files of max_file_mb {rc.max_file_mb:g}: a new file "
                           "deletes the last flight", False))
    return out
