"""The telemetry streams (docs/interfaces.md): one snapshot of the service per call, to
zenoh and into the flight recording, encoded on the telemetry thread so the event loop
is not held up by it."""

from __future__ import annotations

import numpy as np


def publish_telemetry(svc, last_route):
    """Publish state, force, mpc, gp, routes, corridor, timing and health of ``svc`` (an
    OnboardService); the global route and corridor only when the route is new. Returns
    the route published last."""
    auto, now = svc.autonomy, svc.clock()
    bus = _Fanout(svc.bus, svc.recorder, now)
    sup = svc.supervisor
    e_f, source = svc.forces.current(now)
    x = svc.fc.x
    bus.publish("state", {
        "t_s": now, "p_W_m": x[0:3] if x is not None else None,
        "v_W_mps": x[3:6] if x is not None else None,
        "q_WB": x[6:10] if x is not None else None,
        "odometry_age_s": now - svc.fc.t_measured_s if x is not None else None,
        "odometry_link_lag_s": svc.fc.t_odometry_s - svc.fc.t_measured_s
        if x is not None else None,
        "armed": svc.fc.armed, "fc_mode": svc.fc.mode, "landed": svc.fc.landed,
        "phase": sup.phase.value, "failsafe": sup.failsafe.value, "cause": sup.cause,
        "control": svc.control.value, "goal_W_m": sup.goal_W_m})
    bus.publish("force", {"t_s": now, "e_f_W_mps2": e_f, "source": source})
    mpc = auto.state.mpc
    if mpc is not None:
        bus.publish("mpc", {"t_s": now, "status": mpc.status.value, "reason": mpc.reason,
                            "pred_p_W_m": mpc.predicted_x[:, 0:3], "thrust": mpc.thrust,
                            "qp_iterations": mpc.qp_iterations,
                            "w_B_radps": mpc.w_B_radps})
    if auto.mpc.gp is not None and x is not None:
        mean, var = auto.mpc.gp.predict(x[3:6][None, :])
        bus.publish("gp", {"t_s": now, "v_W_mps": x[3:6], "mean_mps2": mean[0],
                           "var": var[0]})
    route = auto.state.route
    if route is not None and route is not last_route:
        last_route = route
        t = np.linspace(0.0, route.duration_s, 60)
        bus.publish("route/global", {"t0_s": route.t0_s, "duration_s": route.duration_s,
                                     "p_W_m": route.state_at(t)[0]})
        polys = auto.corridor_of(route) or []
        bus.publish("corridor", {"t0_s": route.t0_s, "polyhedra": [
            {"A": p.A, "b": p.b, "p1": p.p1, "p2": p.p2} for p in polys]})
    local = auto.state.local
    if local is not None:
        for name in ("whole_route", "safe_route", "committed_route"):
            piece = getattr(local, name)
            bus.publish(f"route/{name.split('_')[0]}", {"t_s": now,
                                                        "p_W_m": piece.p_W_m[::4]})
    rep = svc.stats.summary()
    bus.publish("timing", {"t_s": now, "tick_ms": rep["tick_ms"], "plan_ms": rep["plan_ms"],
                           "latency_ms": rep["latency_ms"], "wake_ms": rep["wake_ms"],
                           "setpoint_period_ms": rep["setpoint_period_ms"],
                           "cpu_percent": svc.cpu_percent()})
    bus.publish("health", {"t_s": now, "link_up": now - svc.fc.t_heartbeat_s <
                           svc.cfg.link.heartbeat_timeout_s,
                           "failsafe": sup.failsafe.value, "cause": sup.cause,
                           "missed_deadlines": svc.stats.missed_deadlines,
                           "mpc_failures": svc.stats.mpc_failures,
                           "zenoh_dropped": svc.stats.zenoh_dropped,
                           "codec": vars(svc.link.codec.stats),
                           "battery_pct_V": svc.fc.battery,
                           "plan_status": auto.state.last_plan_status,
                           "solver": svc.stats.solver,
                           # the scale of every thrust setpoint, estimated in flight
                           "hover_thrust": float(auto.mpc.hover_thrust)})
    return last_route


class _Fanout:
    """publish(stream, obj) to zenoh and to the recorder, where each is on."""

    def __init__(self, bus, recorder, t_s: float) -> None:
        self.bus, self.recorder, self.t_s = bus, recorder, t_s

    def publish(self, stream: str, obj: dict) -> None:
        if self.bus is not None:
            self.bus.publish(stream, obj)
        if self.recorder is not None:
            self.recorder.telemetry(self.t_s, stream, obj)
